"""Scripts reproducing the thesis's figures and the benchmarks (outputs under experiments/out/)."""
