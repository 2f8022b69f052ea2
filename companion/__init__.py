"""The forcedland application: config, trigger monitor, forced-landing state machine,
task orchestration, decision journal and the ``forcedland`` CLI."""
