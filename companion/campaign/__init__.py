"""Monte Carlo safety campaigns: a TOML spec of scenarios × faults × wind × seeds (:mod:`spec`),
run on local processes (:mod:`runner`) or a Ray cluster (:mod:`ray_runner`), one Parquet row
per run (:mod:`results`), and an HTML report (:mod:`report`). CLI: ``forcedland campaign``,
``forcedland campaign-report`` (:mod:`companion.cli_campaign`)."""
