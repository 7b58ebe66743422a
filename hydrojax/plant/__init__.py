"""A user's machine as a file (``hydrojax plant init|check|diff``, ``--plant FILE``).

``load(path) -> Params``; ``read(path) -> PlantFile`` (with the rig, the fit metadata and
the file's hash); ``save(params, path, rig=None)``; ``diff(a, b)``; ``with_entries`` for the
``--set KEY=VALUE`` edits. The format is described in ``hydrojax.plant.file``."""

from hydrojax.plant.file import (
    SCHEMA,
    SCHEMA_VERSION,
    PlantFile,
    PlantFileError,
    diff,
    dumps,
    entries,
    entry_of,
    load,
    parse,
    read,
    save,
    with_entries,
)

__all__ = ["SCHEMA", "SCHEMA_VERSION", "PlantFile", "PlantFileError", "diff", "dumps",
           "entries", "entry_of", "load", "parse", "read", "save", "with_entries"]
