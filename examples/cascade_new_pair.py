"""Chapter 6's cascade teleoperator for a new master/slave pair (docs/cascade.md walks it).

Slave (m = 4 blocks, p = 2 joints): a flexible-joint electric arm, one first-order block per
energy store, in the order power flows from the environment port to the actuator::

    x1  link velocity     N11 = link inertia Jl     L1 = link viscous friction + environment damper
    x2  shaft torque      N12 = shaft compliance    L2 = series (Maxwell) damping of the shaft
    x3  rotor velocity    N13 = reflected rotor     L3 = rotor friction
    x4  winding current   N14 = inductance          L4 = winding resistance    u1 = voltage
    couplings M1 = I (shaft torque on link), M2 = I (twist rate = rotor - link), M3 = Kt

Master (n = 2 blocks): a direct-drive haptic handle::

    y1  handle velocity   N21 = handle inertia      O1 = handle damping
    y2  winding current   N22 = inductance          O2 = resistance            u2 = voltage
    coupling K1 = Kt of the handle motor

Run ``python examples/cascade_new_pair.py [--design 2nd-order] [--png out.png]``: it builds
the controller, simulates 6 s of an operator pushing against an environment, and prints the
coordination error and the passivity verdicts w.r.t. (6.13).
"""

import argparse

import jax
import numpy as np

import hydrojax
from hydrojax.controllers import cascade
from hydrojax.passivity import cascade as pcascade


def slave_master(env_damping=0.3):
    """The block matrices of (6.1) for the pair in the module docstring (SI units)."""
    I = np.eye(2)
    Jl = np.array([[1.2, 0.3], [0.3, 0.6]])  # kg m^2, coupled links
    k_shaft = 400.0  # N m / rad
    return cascade.CascadeParams(
        # slave x1..x4
        N1=np.stack([Jl, I / k_shaft, 0.2 * I, 2e-3 * I]),
        # the environment's damper is part of the port block's dissipation (a linear
        # passive impedance at a port is a block's L or O)
        L=np.stack([(0.2 + env_damping) * I, 1e-2 * I, 0.05 * I, 1.0 * I]),
        M=np.stack([I, I, 5.0 * I]),
        # master y1..y2
        N2=np.stack([np.array([[0.05, 0.01], [0.01, 0.03]]), 1e-3 * I]),
        O=np.stack([0.02 * I, 2.0 * I]),
        K=np.stack([0.5 * I]),
        # design freedom: extra damping of the coordination error dynamics (6.19) (the
        # plant's own O1, L1 are small, so e would converge slowly without it)
        coord_damping=np.stack([5.0 * I, 0.0 * I]),
    )


def efforts():
    """Operator torque on the handle (T2) and an environment disturbance on the link (T1):
    smooth, so the laws get their exact time derivatives."""
    return cascade.sinusoids(
        2,
        T1=[((-0.4, 0.2), 2.0, (0.0, 1.0))],
        T2=[((0.6, 0.3), 1.3, (0.0, 0.5)), ((0.2, -0.2), 3.1, (1.0, 0.0))],
    )


def main(argv=None):
    hydrojax.configure()  # float64
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--design", default="m-order", choices=["m-order", "2nd-order"])
    ap.add_argument("--duration", type=float, default=6.0)
    ap.add_argument("--png", default=None, help="write a plot of the run (matplotlib Agg)")
    args = ap.parse_args(argv)

    params = slave_master()
    ctl = cascade.build(params, locked=args.design)
    print(f"built: m={ctl.m} slave blocks, n={ctl.n} master blocks, p={ctl.p} DOF, "
          f"locked blocks r={ctl.r} ({args.design})")
    for k, v in ctl.diagnostics().items():
        print(f"  {k:18s} {v: .4g}")

    eff = efforts()
    a = ctl.prepare(eff)
    dt, substeps = 1e-3, 4
    n = int(round(args.duration / dt))
    sim = jax.jit(lambda a_, X: ctl.simulate(a_, X, n, dt=dt, substeps=substeps))
    coords = jax.jit(jax.vmap(lambda t, X: ctl.coordinates(t, X, a)))

    # run A: start coordinated, everything at rest; the operator pushes, the environment
    # pushes back. e stays 0 (to roundoff) and (6.13) holds with W = W_L exactly.
    Xa = ctl.coordinated_state(a)
    tra = sim(a, Xa)
    e_a = np.asarray(coords(tra.t, tra.y)[0][:, 0])
    print(f"A (coordinated start): max |x1 - y1| = {np.abs(e_a).max():.2e} rad/s, "
          f"link speed range {np.ptp(np.asarray(tra.y.x[:, 0]), axis=0).round(3)} rad/s")
    v = pcascade.verify(ctl, a, Xa, n, dt=dt, substeps=substeps)
    print(f"  passivity w.r.t. (6.13), W_L + V: {v.verdict} (deficit {v.deficit:.2e} J, "
          f"margin {v.margin:.2e} J)")

    # run B: start uncoordinated (the handle 0.05 rad/s ahead of the arm): e -> 0
    # exponentially through (6.19); (6.13) holds up to theorem 3's bounded transient.
    Xb = ctl.initial_state(np.zeros((4, 2)), np.array([[0.05, -0.03], [0.0, 0.0]]))
    trb = sim(a, Xb)
    e_b = np.asarray(coords(trb.t, trb.y)[0][:, 0])
    late = np.asarray(trb.t) >= 0.5
    print(f"B (uncoordinated start): |x1 - y1| from {np.abs(e_b[0]).max():.2e} to "
          f"{np.abs(e_b[late]).max():.2e} rad/s after 0.5 s "
          f"(target rate {ctl.diagnostics()['coordination_rate']:.3g} 1/s)")
    for supply in ("teleop", "locked"):
        v = pcascade.verify(ctl, a, Xb, n, dt=dt, substeps=substeps, supply=supply)
        what = "(6.13), W_L + V" if supply == "teleop" else "e_perp'(T1 + T2), W_L"
        print(f"  passivity w.r.t. {what}: {v.verdict} (deficit {v.deficit:.2e} J, "
              f"margin {v.margin:.2e} J)")

    if args.png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        t = np.asarray(tra.t)
        fig, ax = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
        ax[0].plot(t, np.asarray(tra.y.y[:, 0]), label=["master y1[0]", "master y1[1]"])
        ax[0].plot(t, np.asarray(tra.y.x[:, 0]), "--", label=["slave x1[0]", "slave x1[1]"])
        ax[0].set_ylabel("A: port velocity (rad/s)")
        ax[0].legend(fontsize=7, ncol=2)
        led = np.asarray(tra.y.ledger)
        st = jax.vmap(lambda t_, X: ctl.storage(t_, X, a))(tra.t, tra.y)
        ax[1].plot(t, led[:, 0], label="∫ x1ᵀT1 + y1ᵀT2 (6.13)")
        ax[1].plot(t, np.asarray(st["total"] - st["total"][0]), "--",
                   label="W_L + V − W(0)")
        ax[1].set_ylabel("A: energy (J)")
        ax[1].legend(fontsize=7)
        ax[2].semilogy(t, np.abs(e_b) + 1e-300)
        ax[2].set_ylabel("B: |e| = |x1 − y1|")
        ax[2].set_xlabel("t (s)")
        fig.tight_layout()
        fig.savefig(args.png, dpi=120)
        print(f"wrote {args.png}")


if __name__ == "__main__":
    main()
