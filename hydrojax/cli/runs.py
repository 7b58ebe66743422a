"""The digging task's runs that ``simulate`` and ``demo`` share: one stored program of rho,
its runs side by side, and their summaries."""

import importlib

from hydrojax.cli import plant as cli_plant
from hydrojax.numerics.solvers import RK4, Adaptive

RIG_HELP = ("sensors and valve: ideal (default), the thesis rig's noise, quantisation "
            "and valve deadband (hydrojax.plant.rig.thesis_rig), or the plant file's [rig]")
SUBSTEPS_HELP = ("RK4 sub-steps per 1 ms sample (default %(default)s). The kinematic "
                 "loop's one-sample error is 3e-7 of each state's range at 10, 6e-6 at "
                 "3, 2e-5 at 2 (docs/performance.md, \"forward_sampled\")")


PASSIVATIONS = ("tank", "midpoint", "observer", "none")


def add_law_arguments(p):
    """``--continuous`` and ``--passivation``: which implementation of the law runs."""
    p.add_argument("--continuous", action="store_true",
                   help="the continuous-time law of the theorems (default: the 1 kHz sampled "
                        "law, as the rig ran it)")
    p.add_argument("--passivation", default=None, choices=PASSIVATIONS,
                   help="how the sampled law is made passive as implemented: tank (default: "
                        "midpoint hold + energy tank), midpoint, observer (Hannaford-Ryu) or "
                        "none (the thesis's plain hold); docs/passivity.md")


def passivation_of(args):
    """The ``Controller.passivation`` of ``--passivation`` (``ValueError`` with
    ``--continuous``, which has no hold to passivate)."""
    if args.continuous:
        if args.passivation not in (None, "none"):
            raise ValueError(f"--passivation {args.passivation}: the continuous-time law "
                             "(--continuous) has no hold to passivate; drop one of them")
        return None
    if args.passivation is None:
        return "default"
    return None if args.passivation == "none" else args.passivation


def run_teleop(kind, model, rhos, alpha_in, duration, plant, derivative="exact", sampled=True,
               rig="ideal", log=None, solver=RK4(), passivation="default", scenario="digging"):
    """Simulate the digging task at each rho: one jitted program of rho, stored between
    runs (``cli.programs``), its runs side by side on the cores (docs/performance.md, "The
    command line's runs"). ``plant``: a ``cli.plant.Plant``. Returns the controller and, per rho,
    (rho, trajectory, signals, metrics, setup). ``scenario``: a name of ``teleop.SCENARIOS``."""
    import jax
    import jax.numpy as jnp

    from hydrojax import teleop
    from hydrojax.cli import programs as cli_programs
    from hydrojax.numerics import paths

    ctrl = teleop.Controller(kind=kind, model=model, derivative=derivative, sampled=sampled,
                             passivation=passivation)
    rig_ = cli_plant.rig_of(rig, plant)
    config = dict(kind=kind, model=model, derivative=derivative, sampled=sampled,
                  passivation=ctrl.passivation,
                  plant=paths.fingerprint((plant.params, rig_)), rig=rig,
                  alpha_in=float(alpha_in), duration=float(duration),
                  solver=repr(solver), scenario=scenario)

    def build():

        from hydrojax.io.units import INCH

        base = teleop.make_setup(ctrl, params=plant.params, alpha=alpha_in * INCH, rig=rig_,
                                 scenario=teleop.scenario(scenario))

        def one(rho):
            s = paths.put(base, "gains.rho", rho)
            traj = teleop.simulate(ctrl, s, duration, solver=solver)
            return traj, teleop.signals(traj, s), teleop.metrics(traj, s), s

        return one

    outs = cli_programs.stored("digging", build, config, log=log).map(
        [(jnp.asarray(rho, dtype=float),) for rho in rhos])
    outs = jax.device_get(outs)  # NumPy from here: slicing jax arrays compiles each slice
    return ctrl, [(rho, *out) for rho, out in zip(rhos, outs)]


def solver_of(args):
    """The ``solver`` of ``--method``: ``RK4(--substeps)`` or ``Adaptive(--rtol)``."""
    return RK4(args.substeps) if args.method == "rk4" else Adaptive(rtol=args.rtol)


def run_summary(traj, met):
    """``teleop.summary`` of a run, with ``status`` (``ok`` or ``diverged``) and, for a
    diverged run, its ``reason``."""
    from hydrojax import teleop

    out = teleop.summary(traj, metrics_=met)
    out["status"] = "ok" if out["finite"] else "diverged"
    if not out["finite"]:
        out["reason"] = teleop.divergence_reason(out["diverged_at_s"])
    return out


def preload_plotting():
    """Import matplotlib (~0.8 s) in a thread while the simulation, which releases the GIL,
    runs; an import error is left for the plotting call to raise."""
    for name in ("hydrojax.cli.plots", "matplotlib.backends.backend_agg"):
        try:
            importlib.import_module(name)
        except ImportError:
            return
