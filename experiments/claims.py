"""The results table of docs/results.md, generated from the JSON files the
experiment scripts and the benchmarks write under experiments/out/ (never typed by hand).

Each thesis claim is set beside the simulated number, with a verdict computed from the
numbers by the rule stated in its row, and — where they disagree — the reason (the
findings of docs/teleoperation.md). Run after the scripts (``python -m experiments``
runs them all, then this): ``python -m experiments.claims [--check]``; ``--check`` exits 1
if docs/results.md is not what the JSON files give.
"""

import json
import os
import re
import sys

from experiments._common import OUT

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BEGIN, END = "<!-- results:begin (python -m experiments.claims) -->", "<!-- results:end -->"
RINGING = 8  # local extrema in the 1.1 s contact window: >= 4 cycles of a mode
LINKS = ("stick", "bucket")


def _load(name, out_dir):
    path = os.path.join(out_dir, f"{name}.json")
    if not os.path.exists(path):
        return None
    with open(path) as f:
        return json.load(f)


def _g(x):
    return "—" if x is None else f"{x:.2g}"


def _g3(x):  # a goal's value: 0.203 is not 0.2 beside a goal of 0.2
    return "—" if x is None else f"{x:.3g}"


def _links(v, fmt=_g):
    return " / ".join(fmt(x) for x in v)


def _maxE(res):
    return max(max(r["max_abs_coordination_error_in"]) for r in res["runs"])


def _range_over(run, T):
    s = run["series_100hz"]
    rows = [f for t, f in zip(s["t"], s["locked_force"]) if t <= T + 1e-9]
    return [max(f[i] for f in rows) - min(f[i] for f in rows) for i in range(2)]


def _extrema(res, key):
    vals = [x for r in res["runs"] for x in r[key] if x is not None]
    return max(vals) if vals else None


def claims(out_dir=OUT):
    """Rows (claim, source, thesis, simulated, verdict, why) from whatever JSON exists."""
    rows = []
    v = _load("fig3_5_valve_bode", out_dir)
    if v:
        bw = [link["bandwidth_hz"] for link in v["links"]]
        mis = max(link["max_abs_dB_misfit"] for link in v["links"])
        rows.append(("valve bandwidth U → xv", "§7.1, Fig. 3.5", "≈ 50 Hz",
                     f"{_links(bw)} Hz (fitted, stick / bucket)",
                     "agrees" if all(30 <= b <= 70 for b in bw) else "differs",
                     "Table 3.1's Ω1; recovered from a PRBS test to "
                     f"{max(link['Omega1_rel_error'] for link in v['links']):.1%}"))
        rows.append(("first-order valve model fits the response", "Fig. 3.5",
                     "fit close to data", f"max misfit {mis:.2g} dB over the excited band",
                     "agrees" if mis < 3 else "differs",
                     "synthetic data (no measured valve response is available)"))
    f = _load("fig3_7_pose_forces", out_dir)
    if f:
        res, sig, r2 = max(f["rms_residual_N"]), f["force_noise_N"], min(f["r2"])
        # "close agreement": down to the load cells' noise, or 99 % of the force explained
        ok = res <= 1.2 * sig or r2 >= 0.99
        rows.append(("modelled load forces match measured ones across poses", "Fig. 3.7",
                     "close agreement", f"residual RMS {_links(f['rms_residual_N'])} N against "
                     f"{sig:g} N sensor noise (R² {_links(f['r2'], lambda x: f'{x:.4f}')}, "
                     f"{len(f['poses_strokes_in'])} poses)",
                     "agrees" if ok else "differs",
                     ("the model explains the forces down to the load-cell noise"
                      if res <= 1.2 * sig else
                      "the model explains all but a fraction 1 − R² of the forces; the "
                      "residual above the load-cell noise is the filtered accelerations' "
                      "bias on the calibrated arm's inertial forces (docs/identification.md)")
                     + ". Synthetic poses test, inertia and friction fitted from 30 % off; "
                     "the boom (locked) has no counterpart"))
    kin, l4, l2 = (_load(n, out_dir) for n in ("fig7_3_kinematic", "fig7_5_locked4",
                                              "fig7_7_locked2"))
    rig = _load("rig_errors", out_dir)
    if rig:
        def err(kind, case):
            return max(rig["controllers"][kind][case]["max_abs_coordination_error_in"])

        causes = {"kinematic": "its (4.8) design neglects the arm's inertia and the fluid "
                               "(the ideal-sensor error); the rig's position sensors add "
                               "the rest",
                  "locked4": "the cylinder position sensors' 0.0025 in resolution and noise "
                             "set nearly all of it",
                  "locked2": "the cylinder position sensors' 0.0025 in resolution and noise "
                             "set nearly all of it; the thesis's number needs sensors about "
                             "twice as fine as the ones assumed (rig ×0.5)"}
        for kind, src, label in (("kinematic", "§7.2, Fig. 7.3", "kinematic"),
                                 ("locked4", "§7.3.1, Fig. 7.5", "4th-order locked"),
                                 ("locked2", "§7.3.2, Fig. 7.7", "2nd-order locked")):
            bound, e, e0 = rig["thesis_in"][kind], err(kind, "rig"), err(kind, "ideal")
            ratio = bound / e
            rows.append((f"max coordination error, {label}", src, f"within {bound:g} in",
                         f"{e:.2g} in with the rig's sensors and valve ({e0:.2g} in ideal)",
                         "agrees (bound)" if e <= bound else "differs",
                         f"{causes[kind]} (experiments/rig_errors.py)"
                         + (f"; {ratio:.0f}× below the thesis's hardware number "
                            "(docs/teleoperation.md, finding 3)" if ratio >= 3 else "")))
        e = {"kinematic": err("kinematic", "rig"), "4th": err("locked4", "rig"),
             "2nd": err("locked2", "rig")}
        order = " > ".join(sorted(e, key=e.get, reverse=True))
        close = abs(e["4th"] - e["2nd"]) / max(e["4th"], e["2nd"])
        fb = _load("flexible_boom", out_dir)
        boom_note = "a flexible boom (experiments/flexible_boom.py)"
        if fb:
            r = fb["sensors"]["ideal"]["ratio_4th_over_2nd"]
            f = fb["frequencies_hz"]
            boom_note = (f"a flexible boom of {f[0]:g}–{f[-1]:g} Hz (4th/2nd error ratio "
                         f"{min(r):.2f}–{max(r):.2f}, ideal sensors)")
        rows.append(("coordination ranks kinematic > 4th > 2nd", "ch. 7", "kinematic > 4th > 2nd",
                     order, "agrees" if order == "kinematic > 4th > 2nd" else "differs",
                     "" if order == "kinematic > 4th > 2nd" else
                     f"the 4th- and 2nd-order errors are within {close:.0%} of each other, "
                     "with ideal sensors and with the rig's, at every reading of Table 3.2: "
                     "the thesis's decade between them is not reproduced, neither with the "
                     f"rig's derivative estimates nor on {boom_note}; "
                     "docs/teleoperation.md, finding 3"))
    if l4 and l2:
        T = min(l4["duration_s"], l2["duration_s"])
        ratios = []
        for r4, r2 in zip(l4["runs"], l2["runs"]):
            a, b = _range_over(r4, T), _range_over(r2, T)
            ratios += [b[i] / a[i] for i in range(2) if a[i] > 0]
        lo, hi = min(ratios), max(ratios)
        rows.append(("locked-force range, 2nd-order / 4th-order", "§7.3.2, Figs. 7.6, 7.8",
                     "≈ 20 %", f"{lo:.0%} … {hi:.0%} (links × ρ = 12, 18; first {T:g} s)",
                     "agrees" if 0.1 <= lo and hi <= 0.4 else "differs",
                     "" if 0.1 <= lo and hi <= 0.4 else
                     "both forces are set by the operator model (its impedance and the load "
                     "it holds) as much as by the plant: docs/teleoperation.md, finding 5"))
    if kin:
        n = _extrema(kin, "haptic_extrema")
        rows.append(("haptic torque oscillates on box contact, kinematic", "§7.2, Fig. 7.4",
                     "severe oscillation", "no contact" if n is None else
                     f"{n} extrema in the contact window (ringing ≥ {RINGING})",
                     "—" if n is None else "agrees" if n >= RINGING else "differs",
                     "the sampled law rings at the sample rate's Nyquist frequency: (4.8)'s "
                     "FL = Fe feeds the box's stiffness straight into the valve command, as "
                     "if the fluid were rigid — the thesis's cause, the neglected "
                     "compressibility (docs/teleoperation.md, finding 4)" if n is not None
                     and n >= RINGING else "" if n is None else
                     "no ringing on contact: docs/teleoperation.md, finding 4"))
    for res, src, label in ((l4, "§7.3.1, Fig. 7.6", "4th-order"),
                            (l2, "§7.3.2, Fig. 7.8", "2nd-order")):
        if not res:
            continue
        n = _extrema(res, "locked_force_extrema")
        rows.append((f"no oscillation of the locked-system force on contact, {label}", src,
                     "none", "no contact" if n is None else
                     f"{n} extrema in the contact window (ringing ≥ {RINGING})",
                     "—" if n is None else "agrees" if n < RINGING else "differs",
                     f"the operator model does not reach the box in the {res['duration_s']:g} s"
                     " run" if n is None else
                     "" if n < RINGING else
                     "the locked-system force rings: the designed dynamics are not met at "
                     "contact (docs/teleoperation.md, finding 4)"))
    sw = _load("rho_sweep", out_dir)
    if sw:
        def verdicts(case):  # no verdict: the point's run diverged
            return sorted({r.get("verdict") or "diverges" for r in case["rows"]})

        proved = {k: c for k, c in sw["cases"].items() if c["law"] == "continuous"}
        ok = all(set(verdicts(c)) <= {"passive"} for c in proved.values())
        desc = "; ".join(f"{k} ({len(c['rows'])} ρ in {min(c['rho']):.3g} … {max(c['rho']):.3g}, "
                         f"{c['duration_s']:g} s): {', '.join(verdicts(c))}"
                         for k, c in proved.items())
        rows.append(("passive for every power scaling ρ (the continuous-time designs)",
                     "theorems 1, 4", "passive for all ρ", desc,
                     "agrees" if ok else "differs",
                     "verdicts of `hydrojax.passivity` (base and step/2 runs)" if ok else
                     "see docs/passivity.md"))
        impl = {k: c for k, c in sw["cases"].items() if c["law"] == "sampled"}
        if impl:
            desc = "; ".join(f"{k}: {', '.join(verdicts(c))}" for k, c in impl.items())
            bad = any(set(verdicts(c)) - {"passive"} for c in impl.values())
            rows.append(("the 1 kHz sampled-data 2nd-order law, same test", "§7.3.2 (as run)",
                         "(not claimed)", desc, "—",
                         "holding the valve law over 1 ms leaves the z-rows of (5.32) "
                         "unenforced between samples (docs/passivity.md)" if bad else ""))
    sp = _load("sampled_passivity", out_dir)
    if sp:
        H = max(sp["horizons_s"])
        rhos = ", ".join(f"{r:g}" for r in sp["rho"])
        parts, notes = [], []
        for kind, c in sp["controllers"].items():
            vs = sorted({v["verdict"] for v in c["verdicts"][f"{H:g}"]})
            parts.append(f"{kind}: {', '.join(vs)}")
            d = c["deficit_J"]
            i = sp["rho"].index(12.0) if 12.0 in sp["rho"] else 0
            restored = [r for r in sp["rates_hz"]
                        if all(x is not None and x <= 1e-6 for x in d[f"{r:g}"])]
            at = ", ".join(f"{_g(d[f'{r:g}'][i])} J at {r / 1000:g} kHz" for r in sp["rates_hz"])
            notes.append(f"{kind} {at}"
                         + (f" (passive at every ρ from {min(restored) / 1000:g} kHz)"
                            if restored else ""))
        rows.append((f"the three 1 kHz sampled laws as the thesis held them "
                     f"(`--passivation none`), {H:g} s digging, ρ ∈ {{{rhos}}}",
                     "ch. 7 (as run)", "(theorems are continuous-time)", "; ".join(parts), "—",
                     "energy created beyond the supply over one cycle at ρ = 12: "
                     + "; ".join(notes) + "; the default implementation (midpoint hold + "
                     "energy tank) is passive at every ρ (docs/passivity.md, \"Passive as "
                     "implemented\")"))
    return rows


def _bench(out_dir):
    b = _load("benchmarks", out_dir)
    quick = False
    if b is None:
        b, quick = _load("benchmarks_quick", out_dir), True
    if b is None:
        return None, None, None
    from experiments import benchmarks

    devices = f", {len(b['jax_devices'])} device(s)" if "jax_devices" in b else ""
    mode = ("quick mode" if quick else "full mode") + f", jax {b.get('jax')}" + devices
    return benchmarks.goals(b), mode, b


def _details(b):
    """Generated notes on the benchmark numbers (what each ratio is made of)."""
    out = []
    fs = b.get("forward_sampled", {})
    if "hydrojax_s" in fs:
        sp = "; ".join(f"{k} {_g(v['s'])} s (rtol {_g(v['rtol'])})" if v["s"] is not None
                       else f"{k}: accuracy not reached" for k, v in fs["scipy"].items())
        t = fs["scipy_timed"]
        out.append(f"forward_sampled: {fs['seconds']:g} s of the {fs['controller']} at a "
                   f"one-sample error of {fs['stated_accuracy']:g} of each state's range "
                   f"(reached with {fs['substeps']} RK4 sub-steps, "
                   f"{fs['hydrojax_local_error']:.1e}): hydrojax {fs['hydrojax_s']:.3g} s, "
                   f"diffrax {fs['diffrax_s']:.3g} s (ratio in three alternating runs: "
                   + ", ".join(f"{r:.2f}" for r in fs["ratio_vs_diffrax_per_round"])
                   + f"), scipy restarted each sample: {sp}; scipy timed on "
                   f"{len(t['windows_start_sample'])} windows of {t['window_samples']} "
                   f"samples and scaled by {t['scaled_by']:g} (commit {fs.get('commit')}).")
    se = b.get("sweep_e2e", {})
    if "hydrojax_s" in se:
        out.append(f"sweep_e2e: `{se['command']}` ({se['points']} points, "
                   f"{se['hydrojax_substeps']} sub-steps) {se['hydrojax_s']:.3g} s wall, "
                   f"{se['hydrojax_includes']}; scipy {se['scipy_method']} (rtol "
                   f"{_g(se['scipy_rtol'])}) {se['scipy_wall_s']:.3g} s for "
                   f"{se['scipy_points_timed']} points × {se['scipy_seconds_timed']:g} s "
                   f"in 2 processes, scaled by {se['scipy_scaled_by']:g} to "
                   f"{se['scipy_s']:.3g} s (commit {se.get('commit')}).")
    gc = b.get("grad_closed_loop", {})
    if "reverse_s" in gc:
        out.append(f"grad_closed_loop: {gc['seconds']:g} s, {gc['controller']}, "
                   f"{gc['parameters']} plant parameters, {gc['reverse_mode']}: forward "
                   f"{gc['forward_s']:.3g} s, gradient {gc['reverse_s']:.3g} s (alternating runs: "
                   + ", ".join(f"{r:.2f}" for r in gc["reverse_over_forward_per_round"])
                   + f"×), XLA buffers {gc['peak_mem_gib']:.2g} GiB "
                   f"(commit {gc.get('commit')}).")
    cs = b.get("cold_start", {})
    if "rounds" in cs:
        out.append(f"cold_start: `{cs['command']}`, first run / rerun per round: "
                   + ", ".join(f"{r['first_s']:.3g} / {r['rerun_s']:.3g} s"
                               for r in cs["rounds"]) + f" (commit {cs.get('commit')}).")
    f = b.get("forward", {})
    if "hydrojax_s" in f:
        sp = "; ".join(f"{k} {_g(v['s'])} s" + ("" if v["reached_accuracy"] else
                                                " (accuracy not reached within the cap)")
                       for k, v in f["scipy"].items())
        calls = {k: v["tried"][-1]["rhs_calls"] for k, v in f["scipy"].items()}
        rk4 = 4 * f["substeps"] * f["seconds"] * f["samples_hz"]
        ad = f.get("adaptive")
        hj = (f"hydrojax RK4 {f.get('hydrojax_rk4_s', f['hydrojax_s']):.3g} s"
              + (f" ({f['hydrojax_traced_s']:.3g} s with the setup traced, as sweeps and "
                 "fits run it)" if f.get("hydrojax_traced_s") else ""))
        if ad:
            hj += (f", hydrojax adaptive (`method='adaptive'`, rtol {ad['rtol']:g}, error "
                   f"{ad['rel_error']:.1e}, {ad['steps']} steps) {ad['s']:.3g} s")
        out.append(f"forward: {f['seconds']:g} s of the closed loop at a stated accuracy of "
                   f"{f['stated_accuracy']:g} (RK4 reaches it with {f['substeps']} sub-steps "
                   f"per sample, error {f['hydrojax_rel_error']:.1e}): {hj}"
                   + f", diffrax {_g(f['diffrax_s'])} s, scipy: {sp}"
                   + ("; every engine compiled with the setup as constants. "
                      if "hydrojax_traced_s" in f else ". ")
                   + f"Field evaluations: hydrojax RK4 {rk4:.0f}"
                   + (f", adaptive {6 * ad['steps']}" if ad and ad.get("steps") else "")
                   + ", scipy " + ", ".join(f"{k} {n}" for k, n in calls.items()) + ".")
    g = b.get("grad", {})
    if "reverse_s" in g:
        scan = g.get("reverse_scan_s")
        out.append(f"grad: {g['seconds']:g} s slave, {g['parameters']} parameters: forward "
                   f"{g['forward_s']:.3g} s, reverse {g['reverse_s']:.3g} s "
                   f"({g['reverse_over_forward']:.3g}×, {g.get('reverse_mode', 'the scan')})"
                   + ("" if scan is None else
                      f", the scan's checkpointed reverse mode {scan:.3g} s "
                      f"({g['reverse_scan_over_forward']:.3g}×)")
                   + ("" if g.get("jacfwd_s") is None else
                      f", forward-mode Jacobian {g['jacfwd_s']:.3g} s "
                      f"({g['jacfwd_over_forward']:.3g}×)")
                   + "; XLA buffers "
                   + ", ".join(f"{g[k]:.3g} GiB {name}" for k, name in (
                       ("peak_mem_gib_adjoint", "adjoint"),
                       ("peak_mem_gib_checkpoint", "checkpointed"),
                       ("peak_mem_gib_no_checkpoint", "not checkpointed"))
                       if g.get(k) is not None) + ".")
    bt = b.get("batch", {})
    if "rows" in bt:
        a = bt.get("array_layout")
        out.append(f"batch ({bt.get('layout', 'array')} layout, speedup per trajectory over "
                   "the faster single run): " + ", ".join(
                       f"{r['batch']}: {r['speedup']:.3g}×" for r in bt["rows"])
                   + (f"; array layout at {a['batch']}: {a['speedup']:.3g}×" if a else "")
                   + (f"; at {bt['rows'][-1]['batch']} in alternating rounds: "
                      + ", ".join(f"{r:.3g}×" for r in bt["rounds_at_largest"])
                      if bt.get("rounds_at_largest") else "") + ".")
    fl = b.get("flops", {})
    if "achieved_gflops" in fl:
        measured = (f"against a measured {fl['measured_peak_gflops']:.0f} GFLOP/s FP64 peak "
                    f"({fl['measured_peak_how']}): "
                    f"{100 * fl['fraction_of_measured_peak']:.2g} %; "
                    if "measured_peak_gflops" in fl else "")
        where = (f"over {fl['devices']} CPU devices, as a sweep runs it, "
                 if fl.get("devices", 1) > 1 else "")
        out.append(f"flops: {fl['achieved_gflops']:.3g} GFLOP/s achieved at batch "
                   f"{fl['batch']} {where}{measured}against the data sheet's "
                   f"{fl['peak_gflops']:.0f} GFLOP/s "
                   f"({fl['cores']} cores × {fl['ghz']:.2f} GHz × {fl['fp64_lanes']} lanes × 2 "
                   f"× {fl['fma_units_assumed']} FMA units, assumed): "
                   f"{100 * fl['fraction_of_peak']:.2g} %.")
    ft = b.get("fit", {})
    if "rows" in ft:
        out.append("fit: " + "; ".join(
            f"{r['case']} {r['wall_s']:.3g} s ({r['iterations']} iterations"
            + (f", simulating its log {r['forward_s']:.3g} s" if "forward_s" in r else "")
            + f", worst error {100 * r['worst_identifiable_rel_error']:.2g} %)"
            for r in ft["rows"]) + f" (commit {ft.get('commit')}).")
    vs = ft.get("scipy")
    if vs:
        out.append(f"fit against scipy: the valve PRBS fit of a {vs['log_s']:g} s log, "
                   f"hydrojax {vs['hydrojax_wall_s']:.3g} s ({vs['hydrojax_iterations']} "
                   f"iterations), scipy least_squares over solve_ivp ({vs['scipy_method']}, "
                   f"rtol {_g(vs['rtol'])}) {vs['scipy_wall_s']:.3g} s "
                   f"({vs['scipy_simulations']} simulations): "
                   f"{vs['speedup_vs_scipy']:.3g}×; the estimates agree to "
                   f"{vs['max_difference_in_std_err']:.2g} standard errors.")
    return out


def markdown(out_dir=OUT):
    lines = ["| claim | thesis | simulated | verdict | why / note |",
             "| --- | --- | --- | --- | --- |"]
    for claim, src, thesis, sim, verdict, why in claims(out_dir):
        lines.append(f"| {claim} ({src}) | {thesis} | {sim} | {verdict} | {why} |")
    goals, how, b = _bench(out_dir)
    if goals:
        lines += ["", f"Benchmarks (`python -m experiments.benchmarks`, {how}; ratios; each "
                      "section's commit and reading of Table 3.2):", "",
                  "| section | quantity | value | goal | met | run |",
                  "| --- | --- | --- | --- | --- | --- |"]
        for r in goals:
            met = "—" if r["met"] is None else "yes" if r["met"] else "**no**"
            sec = b.get(r["section"], {})
            run = (f"{sec.get('commit', '?')}, {sec.get('reading', '?')}" if sec else "—")
            lines.append(f"| {r['section']} | `{r['quantity']}` | {_g3(r['value'])} | "
                         f"{r['goal']} | {met} | {run} |")
        lines += [""] + [f"* {d}" for d in _details(b)]
    return "\n".join(lines)


def _splice(text, block):
    pat = re.compile(re.escape(BEGIN) + ".*?" + re.escape(END), re.S)
    new = f"{BEGIN}\n{block}\n{END}"
    if not pat.search(text):
        raise ValueError(f"claims: no '{BEGIN}' … '{END}' markers to replace")
    return pat.sub(lambda _: new, text)


def targets(out_dir=OUT):
    block = markdown(out_dir)
    out = {}
    for rel in (os.path.join("docs", "results.md"),):
        path = os.path.join(ROOT, rel)
        with open(path) as f:
            old = f.read()
        out[path] = (old, _splice(old, block))
    return out


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    stale = []
    for path, (old, new) in targets().items():
        if old != new:
            stale.append(path)
            if "--check" not in argv:
                with open(path, "w") as f:
                    f.write(new)
    if "--check" in argv and stale:
        print("claims: out of date: " + ", ".join(stale), file=sys.stderr)
        return 1
    print(markdown())
    return 0


if __name__ == "__main__":
    sys.exit(main())
