"""Files and units: ``units`` (the unit tables of logs and plant files), ``logs`` (the log
schema, read and written: CSV, NPZ, JSON), ``atomic`` (every file hydrojax writes is
written whole or not at all)."""
