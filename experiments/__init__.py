"""Scripts reproducing the thesis's figures and the benchmarks (outputs under experiments/out/)."""

import hydrojax

hydrojax.configure()  # the scripts are programs: float64 for every one of them
