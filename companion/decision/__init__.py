"""The decision core, split by kind: :mod:`.model` (data), :mod:`.guards`, :mod:`.handlers`;
the table and ``step()`` are :mod:`companion.statemachine`."""
