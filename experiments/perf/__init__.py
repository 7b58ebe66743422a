"""Performance probes behind the design notes in docs/performance.md and docs/sweep.md: each
measures one choice (compiler emitters, threads, trigonometry, batch layout, integrator,
closed-loop cost) and prints its table. ``python -m experiments.benchmarks`` is the
benchmark; these are for re-deciding a choice when JAX, XLA or the model changes."""
