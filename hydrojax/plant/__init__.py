"""The plant layer: everything that describes a machine, lowest first.

* ``params``: the parameter pytrees (Tables 3.1-3.2) and the valve's passifying gain;
* ``models``: chapter 3's subsystem models, one file each, and their interconnection;
* ``environment``: the operator, the soil and the digging task; ``rig``: the rig's sensors;
* ``file``: a user's machine as a TOML plant file (``hydrojax plant init|check|diff``,
  ``--plant FILE``): ``load(path) -> Params``; ``read(path) -> PlantFile`` (with the rig, the
  fit metadata and the file's hash); ``save(params, path, rig=None)``; ``diff(a, b)``;
  ``with_entries`` for the ``--set KEY=VALUE`` edits. Its names are re-exported here.
"""

import importlib

_FILE = ("SCHEMA", "SCHEMA_VERSION", "PlantFile", "PlantFileError", "diff", "dumps",
         "entries", "entry_of", "load", "parse", "read", "save", "with_entries")


def __getattr__(name):  # the plant file's API, loaded on first use (it imports tomlkit)
    if name in _FILE:
        return getattr(importlib.import_module("hydrojax.plant.file"), name)
    raise AttributeError(f"module 'hydrojax.plant' has no attribute {name!r}")


__all__ = list(_FILE)
