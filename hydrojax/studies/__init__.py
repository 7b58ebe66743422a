"""Studies built on the closed loop: ``sweep`` (batched grids over gains, ρ and parameters),
``synthetic_logs`` (logged runs of a known plant, for the identification tools) and
``slave_demo`` (the valve-driven backhoe alone, the integrators' test case)."""
