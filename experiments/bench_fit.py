"""Wall time of the identification fits (docs/identification.md), one process, from 30 %
off with realistic sensor noise, beside the time to simulate the same logs; the worst
identifiable parameter's error (goal: within 1 %); and the valve PRBS fit against what a
user would otherwise write, scipy ``least_squares`` over the same model in ``solve_ivp``
(``scipy_comparison``). Prints a table (stderr) and one JSON object (stdout).

Run: ``python experiments/bench_fit.py [--quick]`` (``--quick``: shorter logs).
"""

import json
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

import hydrojax as hj
from experiments._common import log as say
from experiments._common import scaled
from hydrojax.numerics import compiler
from hydrojax.studies import synthetic_logs
from identification import inertia, parameters, trajectory, valve

SCIPY_LOG_S = 4.0  # s of PRBS log for the scipy comparison: scipy's fit takes ~1 min per s
SCIPY_METHODS = ("RK45", "DOP853", "LSODA")  # the fastest on this model; Radau and BDF,
# with the jitted Jacobian, take 8-15x longer per simulation at the same accuracy
SCIPY_RTOL = 1e-8  # the simulations agree with hydrojax's RK4 to its own error (~6e-7 of
# each state's range); looser, the 2-point Jacobian differentiates the step control's noise
SCIPY_DIFF_STEP = 1e-5  # relative finite-difference step, above that noise


def _worst(res, log):
    errs = []
    for name, v in res.values.items():
        if res.std_err[name] == np.inf:
            continue
        path, _, i = name.partition("[")
        t = np.asarray(log.meta["truth"][path]).ravel()[int(i[:-1]) if i else 0]
        errs.append(abs(v - t) / abs(t))
    return max(errs)


def _start(p):
    return scaled(p, valve={"KQ": 1.3, "Omega1": 0.7, "Omega12": 1.3})


class ScipyValveFit:
    """The valve PRBS output-error fit as a user would write it with scipy: ``solve_ivp``
    over each interval where the logged command is constant (``t_eval`` at the samples),
    on hydrojax's jitted right-hand side (``valve.field``, the parameters one flat vector
    so that no parameter change recompiles), residuals weighted as ``valve.residual_fn``'s
    (``valve.channels``), over ``valve.fit``'s unconstrained coordinates z, by
    ``least_squares(method="lm")`` (MINPACK) with its 2-point Jacobian."""

    def __init__(self, log, nominal, state_range):
        self.nominal = valve.open_valve(nominal)  # as valve.fit
        self.space = parameters.space(self.nominal, valve.GROUPS)
        y0, self.unravel = ravel_pytree(valve._initial_state(log))
        pv, unravel_p = ravel_pytree(self.nominal)
        self.y0 = np.asarray(y0)

        def rhs(t, y, u, pv):
            return ravel_pytree(valve.field(t, self.unravel(y), u, unravel_p(pv)))[0]

        self.rhs = compiler.jit(rhs)
        self.flat = compiler.jit(lambda z: ravel_pytree(self.space.to_params(z))[0])
        self.U = np.asarray(log.stack("U"))[:-1]
        n = len(self.U)
        cut = np.nonzero(np.any(np.diff(self.U, axis=0) != 0, axis=1))[0] + 1
        self.edges = np.r_[0, cut, n]
        self.dt = log.dt
        self.meas, self.scale = valve.channels(log)
        where = self.unravel(jnp.arange(self.y0.size, dtype=float))  # each state's column
        self.columns = {k: np.asarray(getattr(where, k), dtype=int) for k in self.meas}
        self.range = state_range  # the tolerances' per-state scale (states_range)
        self.simulations = 0
        self.rhs(0.0, self.y0, self.U[0], np.asarray(pv)).block_until_ready()

    def simulate(self, pv, method, rtol=SCIPY_RTOL):
        """(n + 1, 10) states at the samples."""
        from scipy.integrate import solve_ivp

        y, out, dt = self.y0, [self.y0], self.dt
        for a, b in zip(self.edges[:-1], self.edges[1:]):
            u = self.U[a]
            sol = solve_ivp(lambda t, y, u=u: np.asarray(self.rhs(t, y, u, pv)), (a * dt, b * dt),
                            y, method=method, rtol=rtol, atol=rtol * 1e-2 * self.range,
                            t_eval=dt * np.arange(a + 1, b + 1))
            if sol.status != 0:
                raise FloatingPointError(f"solve_ivp {method}: {sol.message}")
            out.extend(sol.y.T)
            y = sol.y[:, -1]
        self.simulations += 1
        return np.asarray(out)

    def residual(self, z, method):
        Y = self.simulate(np.asarray(self.flat(jnp.asarray(z))), method)
        return np.concatenate([np.ravel((Y[:, self.columns[k]] - self.meas[k]) / self.scale[k])
                               for k in self.meas])

    def fastest_method(self, z):
        """The fastest of ``SCIPY_METHODS`` for one simulation at z: (method, seconds each)."""
        pv = np.asarray(self.flat(jnp.asarray(z)))
        self.simulate(pv, SCIPY_METHODS[0])  # scipy's and the dispatch's first-call costs
        times = {}
        for m in SCIPY_METHODS:
            t0 = time.perf_counter()
            self.simulate(pv, m)
            times[m] = time.perf_counter() - t0
        return min(times, key=times.get), times

    def fit(self, z0, method, ftol, max_nfev=None):
        from scipy.optimize import least_squares

        self.simulations = 0
        return least_squares(self.residual, np.asarray(z0), args=(method,), method="lm",
                             diff_step=SCIPY_DIFF_STEP, ftol=ftol, max_nfev=max_nfev)


def states_range(log, nominal):
    """Each state's range along the log's simulation (hydrojax's), flattened as
    ``ScipyValveFit``'s state: the scale of scipy's per-state ``atol``."""
    ref = valve.simulate(valve.open_valve(nominal), log).y
    return np.asarray(ravel_pytree(jax.tree_util.tree_map(
        lambda a: jnp.ptp(a, axis=0), ref))[0]) + 1e-12


def scipy_comparison(duration=SCIPY_LOG_S, quick=False):
    """``valve.fit`` against ``ScipyValveFit`` on one PRBS log, from the same 30 %-off
    start at the same relative tolerance (``core.fit``'s ``tol``, scipy's ``ftol``), each
    with its compilation; the two results compared in units of hydrojax's standard
    errors. ``quick``: a 0.2 s log, scipy stopped after a few evaluations."""
    duration = 0.2 if quick else duration
    p = hj.default_params()
    log = synthetic_logs.make("valve-prbs", duration=duration, noise=1.0, seed=1)
    start, tol = _start(p), 1e-8
    t0 = time.perf_counter()
    ours = valve.fit(log, p, start=start, steps=30, tol=tol)
    wall = time.perf_counter() - t0
    scale = states_range(log, p)  # a user would choose these by hand: not timed
    t0 = time.perf_counter()
    user = ScipyValveFit(log, p, scale)
    z0 = user.space.to_z(valve.open_valve(start))
    setup = time.perf_counter() - t0
    method, per_method = user.fastest_method(z0)  # a user's choice: not in scipy's time
    t0 = time.perf_counter()
    res = user.fit(z0, method, tol, max_nfev=3 if quick else None)
    scipy_wall = setup + time.perf_counter() - t0
    theirs = user.space.values(jnp.asarray(res.x))
    apart = {k: abs(theirs[k] - ours.values[k]) / ours.std_err[k] for k in theirs}
    say(f"fit: scipy {method}: {scipy_wall:.1f} s ({user.simulations} simulations), "
        f"hydrojax {wall:.1f} s ({ours.iterations} iterations)")
    return {"log_s": duration, "speedup_vs_scipy": scipy_wall / wall,
            "hydrojax_wall_s": wall, "hydrojax_iterations": ours.iterations,
            "hydrojax_status": ours.status, "scipy_wall_s": scipy_wall,
            "scipy_simulations": user.simulations, "scipy_status": int(res.status),
            "scipy_message": res.message, "scipy_method": method,
            "scipy_one_simulation_s": per_method, "rtol": SCIPY_RTOL,
            "diff_step": SCIPY_DIFF_STEP, "tol": tol,
            "max_difference_in_std_err": max(apart.values()),
            "how": "valve PRBS log (noise=1), both from 30 % off in the same unconstrained "
                   "coordinates; hydrojax: valve.fit (LM, forward-mode Jacobian, RK4 at "
                   "10 sub-steps); scipy: least_squares(method='lm', 2-point Jacobian, "
                   "diff_step) over solve_ivp per constant-command interval on the jitted "
                   "right-hand side, the fastest of SCIPY_METHODS at rtol for one simulation "
                   "(that pick and atol's per-state ranges not timed); each wall time includes "
                   "its compilation"}


def fit_section(quick=False):
    """One row per fit: wall time, iterations, worst identifiable parameter's error; the
    scipy comparison (``scipy_comparison``)."""
    p = hj.default_params()
    cases = [
        ("inertia+friction (poses, LM)", "poses", 10.0 if quick else 60.0, inertia,
         ("inertia", "friction"),
         scaled(p, backhoe={"phi": 1.3, "psi": 0.7, "coulomb": 1.3, "viscous": 0.7})),
        ("valve (PRBS, output error, LM)", "valve-prbs", 2.0 if quick else 12.0, valve,
         ("valve",), _start(p)),
        ("valve (digging, multiple shooting, LM)", "digging", 1.0 if quick else 2.0,
         trajectory, ("valve.KQ", "valve.Omega1"), scaled(p, valve={"KQ": 1.3, "Omega1": 0.7})),
    ][:1 if quick else 3]  # quick: the poses fit only (the PRBS output-error fit compiles
    # for ~30 s, the digging log's closed loop for ~1 min)
    rows = []
    for label, scenario, T, module, groups, start in cases:
        t0 = time.perf_counter()
        log = synthetic_logs.make(scenario, duration=T, noise=1.0, seed=1)
        forward = time.perf_counter() - t0  # simulating the log, compile included
        t0 = time.perf_counter()
        r = module.fit(log, p, start=start, groups=groups, steps=30)
        wall = time.perf_counter() - t0
        rows.append({"case": label, "log_s": T, "parameters": len(r.values),
                     "unknowns": r.identifiability.get("unknowns", len(r.values)),
                     "iterations": r.iterations, "status": r.status, "wall_s": wall,
                     "forward_s": forward, "wall_over_forward": wall / forward,
                     "wall_per_iteration_s": wall / max(r.iterations, 1),
                     "worst_identifiable_rel_error": _worst(r, log)})
    versus = scipy_comparison(quick=quick)
    return {"rows": rows, "total_wall_s": sum(r["wall_s"] for r in rows),
            "speedup_vs_scipy": versus["speedup_vs_scipy"], "scipy": versus,
            "worst_fit_over_simulation": max(r["wall_over_forward"] for r in rows),
            "total_forward_s": sum(r["forward_s"] for r in rows),
            "worst_identifiable_rel_error": max(r["worst_identifiable_rel_error"]
                                                for r in rows),
            "how": "synthetic logs of the default (calibrated) plant, realistic sensor noise "
                   "(noise=1), every fit from 30 % off; forward_s: simulating the log "
                   "(synthetic_logs.make), wall_s: the fit, each with its compile"}


def main(quick=False):
    rows = fit_section(quick)["rows"]
    print(f"{'case':<42}{'log s':>6}{'unknowns':>9}{'iter':>6}{'wall s':>8}{'worst err':>11}",
          file=sys.stderr)
    for r in rows:
        print(f"{r['case']:<42}{r['log_s']:>6.0f}{r['unknowns']:>9}{r['iterations']:>6}"
              f"{r['wall_s']:>8.1f}{r['worst_identifiable_rel_error']:>11.1e}", file=sys.stderr)
    print(json.dumps({"fit": rows}))


if __name__ == "__main__":
    main(quick="--quick" in sys.argv)
