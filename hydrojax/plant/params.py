"""Parameter pytrees, the thesis's defaults (Tables 3.1 and 3.2), and unit conversion.

Internal unit system: SI (m, kg, s, N, Pa, m^3, rad, J, W) everywhere, with one
exception: the valve spool signal ``xv`` and valve commands are in volts (V), the
unit of the Vickers valve's spool-position (LVDT) signal. Thesis units (psi, in, in^2,
lbf) are converted here and nowhere else; see ``docs/modelling.md`` for every decision
the thesis leaves open (units, friction sign, stroke transmission, Gamma, hose volumes,
g, smoothing widths). Each decision is stated once, in the docstring of the field it
concerns, and tested in ``tests/test_params.py``.

Link order. The full arm is ``[boom, stick, bucket]`` (the thesis's x1, x2, x3 of
(3.23): psi_3 appears only in Mx11, so link 1 is the boom). The teleoperated slave of
chapter 7 locks the boom; its two links are ``[stick, bucket]``, driven by joystick
links ``[q1, q2]``. Per-link valve and actuator arrays follow the same order.

Every parameter class is a frozen dataclass registered as a JAX pytree: all fields
are leaves, so ``jax.vmap`` over a batch of parameters and ``jax.grad`` with respect
to any of them work without reshaping. Concrete values are validated on
construction (``ValueError`` naming the field and the accepted range); traced values
are not (validation happens at the boundary, before tracing).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import numpy as np

from hydrojax.io.units import G_STANDARD, IN2, IN3, INCH, LBF, LBF_IN, PSI  # noqa: F401
from hydrojax.numerics import runtime

#: Full-scale spool signal of the Vickers KBFDG4V-5 valve electronics (V).
XV_FULL_SCALE = 10.0


def psi_to_pa(v):
    return np.asarray(v, dtype=float) * PSI


def in_to_m(v):
    return np.asarray(v, dtype=float) * INCH


def in2_to_m2(v):
    return np.asarray(v, dtype=float) * IN2


def in3_to_m3(v):
    return np.asarray(v, dtype=float) * IN3


# --- pytree dataclasses with boundary validation ------------------------------------


def _is_leaf_concrete(v: Any) -> bool:
    if isinstance(v, jax.core.Tracer):
        return False
    return isinstance(v, (int, float, np.ndarray, np.generic, list, tuple, jax.Array))


def _is_concrete(v: Any) -> bool:
    if dataclasses.is_dataclass(v):
        return all(_is_leaf_concrete(leaf) for leaf in jax.tree_util.tree_leaves(v))
    return _is_leaf_concrete(v)


def pytree_dataclass(cls):
    """Frozen dataclass whose fields are all pytree leaves.

    Construction by the user validates concrete values (``cls._validate``; fields named in
    ``cls._optional`` may be None, meaning "not given"); JAX's
    unflattening bypasses ``__init__``, so gradients, tangents and batched or traced
    copies of a parameter pytree (whose leaves need not be physical) are never rejected.
    """

    def __post_init__(self):
        names = [f.name for f in dataclasses.fields(self)]
        values = [getattr(self, n) for n in names]
        optional = getattr(self, "_optional", ())  # fields that may be None ("not given")
        if not all(_is_concrete(v) or (v is None and n in optional)
                   for n, v in zip(names, values)):
            return  # traced: validated at the boundary
        for n, v in zip(names, values):
            if isinstance(v, (list, tuple, int, float)):
                object.__setattr__(self, n, np.asarray(v, dtype=float))
        if hasattr(self, "_validate"):
            self._validate()

    cls.__post_init__ = __post_init__
    cls = dataclasses.dataclass(frozen=True)(cls)
    names = tuple(f.name for f in dataclasses.fields(cls))

    def flatten_with_keys(obj):
        return [(jax.tree_util.GetAttrKey(n), getattr(obj, n)) for n in names], None

    def unflatten(_, leaves):
        obj = object.__new__(cls)
        for n, v in zip(names, leaves):
            object.__setattr__(obj, n, v)
        return obj

    jax.tree_util.register_pytree_with_keys(
        cls, flatten_with_keys, unflatten, lambda obj: ([getattr(obj, n) for n in names], None))
    return cls


def _arr(obj, name):
    try:
        return np.asarray(getattr(obj, name), dtype=float)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{type(obj).__name__}.{name}: expected a real number or array") from e


def check_field(obj, name, *, low=None, strict=True, shape=None, finite=True):
    """Raise ``ValueError`` naming ``Class.field`` unless the value lies in range.

    ``shape`` is the trailing (per-instance) shape; leading axes are a batch (vmapped
    sweeps stack parameter pytrees)."""
    v = _arr(obj, name)
    where = f"{type(obj).__name__}.{name}"
    if shape is not None:
        shape = tuple(shape)
        if v.ndim < len(shape) or v.shape[v.ndim - len(shape):] != shape:
            raise ValueError(f"{where}: expected shape {shape} (after any batch axes), "
                             f"got {v.shape}")
    if finite and not np.all(np.isfinite(v)):
        raise ValueError(f"{where}: expected finite values, got {v.tolist()}")
    if low is not None:
        bad = v <= low if strict else v < low
        if np.any(bad):
            rel = ">" if strict else ">="
            raise ValueError(f"{where}: expected every value {rel} {low}, got {v.tolist()}")
    return v


def _check_per_link(obj, names, low=0.0, strict=True):
    first = _arr(obj, names[0]).shape
    if len(first) < 1 or first[-1] < 1:
        raise ValueError(
            f"{type(obj).__name__}.{names[0]}: expected an array with one value per link, "
            f"got shape {first}"
        )
    for n in names:
        check_field(obj, n, low=low, strict=strict, shape=first[-1:])
    return first[-1]


# --- master joystick (3.1) -----------------------------------------------------------


@pytree_dataclass
class JoystickParams:
    """Inertia of the 2-link planar joystick (3.1), SI (kg m^2), from Lee and Li (2002).

    ``Mq = [[m11 + 2 h c2, m22 + h c2], [m22 + h c2, m22]]`` reproduces the printed
    0.08894 + 0.0142 c2, 0.01125 + 0.0071 c2, 0.01125.
    """

    m11: Any = 0.08894
    m22: Any = 0.01125
    h: Any = 0.0071

    def _validate(self):
        for n in ("m11", "m22", "h"):
            check_field(self, n, low=0.0, strict=(n != "h"), shape=())
        m11, m22, h = (np.asarray(getattr(self, n), dtype=float) for n in ("m11", "m22", "h"))
        # det(Mq) is concave in cos(q2): positive for all q2 iff positive at cos = +-1.
        for c in (-1.0, 1.0):
            if np.any((m11 + 2 * h * c) * m22 - (m22 + h * c) ** 2 <= 0):
                raise ValueError(
                    "JoystickParams: expected Mq(q) positive definite for all q2 "
                    f"(need (m11 + 2h c)m22 > (m22 + h c)^2 at c = +-1), got m11={m11}, "
                    f"m22={m22}, h={h}"
                )


# --- valves (3.3)-(3.17), Table 3.1 --------------------------------------------------


@pytree_dataclass
class ValveParams:
    """First-order Vickers proportional valve (3.16)-(3.17), one entry per link.

    Fields (internal units):
      KQ     no-load flow gain (m/s per V): ``Q1 = A1 KQ xv`` at no load. Table 3.1 prints
             1.85 "1/s" (cap) and 1.79 (rod); (3.3)-(3.4) have a single KQ, so the cap
             value is used for both orifices, read as (in/s)/V because xv is a volt
             signal (Omega12/Omega1 = 0.99 makes U and xv share a unit).
      Omega1 spool pole (rad/s), Table 3.1: 282 (~45 Hz, Fig. 3.5's ~50 Hz bandwidth).
      Omega12 command gain (rad/s), Table 3.1: 280.
      Gamma  load-force feedback gain of the passifying law (3.16), V/(s N). The printed
             "3 N/volt" cannot be used as printed (dimensionally it must be V/(s N), and
             3 V/(s N) would close the spool with 15x full scale at stall). Default:
             the feedback equals a full-scale command at stall,
             ``Gamma = Omega1 * XV_FULL_SCALE / (A1 Ps)`` (0.20 V/(s N)). Any Gamma > 0
             keeps the valve passive w.r.t. (3.13); this value keeps the pressure-feedback
             loop well damped (see ``hydrojax info``).
      Ps     supply pressure (Pa), Table 3.1: 1000 psi.
      feedback  fraction of the passifying pressure feedback ``Gamma FL`` applied
             (dimensionless, [0, 1]): 1 is the passified valve (3.17); 0 the unpassified
             Vickers valve (3.16) driven by ``Omega12 U = Fx``, which is not passive
             (``hydrojax verify --subsystem valve-unpassified``).
    """

    KQ: Any
    Omega1: Any
    Omega12: Any
    Gamma: Any
    Ps: Any
    feedback: Any = 1.0

    def _validate(self):
        _check_per_link(self, ["KQ", "Omega1", "Omega12", "Gamma", "Ps"])
        v = check_field(self, "feedback", low=0.0, strict=False)
        if np.any(v > 1.0):
            raise ValueError(f"ValveParams.feedback: expected values in [0, 1], got "
                             f"{v.tolist()}")


@pytree_dataclass
class SpoolParams:
    """Second-order spool (3.8) with the passifying stroking law (3.9)-(3.12), per link.

    ``eps`` spool inertia (s^2 per unit of U/xv), ``B`` damping gain of (3.9), ``gamma``
    load-force feedback gain (V/(s N) for B = 1), ``mu`` the coupling gain of (3.10)/(3.15),
    ``g2`` the sliding gain of (3.12) (>= 0). The thesis gives no values (its experiments
    use the first-order valve); the defaults place the passified closed loop's poles at
    ``-Omega1`` and ``-10 Omega1`` with B = 1, so the second-order valve matches the
    Vickers valve's bandwidth.
    """

    eps: Any
    B: Any
    gamma: Any
    mu: Any
    g2: Any

    def _validate(self):
        _check_per_link(self, ["eps", "B", "gamma", "mu"])
        check_field(self, "g2", low=0.0, strict=False, shape=_arr(self, "eps").shape)


# --- actuators (3.18)-(3.21), Table 3.1 ----------------------------------------------


@pytree_dataclass
class ActuatorParams:
    """Single-rod cylinder with compressible fluid (3.18), one entry per link.

    ``A1``/``A2`` cap/rod piston areas (m^2); ``V1``/``V2`` cap/rod chamber volumes
    including hoses (m^3), taken constant as in the thesis (hose-dominated). The thesis
    gives no volumes: the default 30 in^3 (0.49 L) per side is about 2.5 m of 1/2-in
    hose plus a mid-stroke chamber; it puts the hydraulic-mechanical modes at a few
    hundred Hz (stick ~260 Hz, bucket ~590 Hz) and is fittable. ``beta`` bulk modulus (Pa),
    Table 3.1: 165000 psi.

    The fluid (``hydrojax.plant.models.actuator``, docs/modelling.md "The fluid"): ``air``
    is the volume fraction of entrained air at atmospheric pressure, per link (or one
    value); 0 is the thesis's constant-``beta`` liquid, ``ENTRAINED_AIR`` (0.5 %) the
    default of Simscape's and MapleSim's hydraulic fluids. The gas is polytropic with
    index ``polytropic`` (1.4: MapleSim's default, adiabatic bubbles at the 20-60 Hz
    hydraulic modes) and its pressure is the chamber's above the cavitation pressure
    ``p_cav`` (Pa absolute; 1 kPa, above mineral oil's vapour pressure at working
    temperature), so the chamber pressure stays above ``p_cav``. ``p_atm`` (Pa) is the
    atmospheric pressure the gauge pressures are measured from.
    """

    A1: Any
    A2: Any
    V1: Any
    V2: Any
    beta: Any
    air: Any = 0.0
    polytropic: Any = 1.4
    p_cav: Any = 1.0e3
    p_atm: Any = 101325.0

    def _validate(self):
        n = _check_per_link(self, ["A1", "A2", "V1", "V2", "beta"])
        air = check_field(self, "air", low=0.0, strict=False)
        if air.ndim and air.shape[-1:] not in ((n,), (1,)):
            raise ValueError(f"ActuatorParams.air: expected one value or one per link ({n}), "
                             f"got shape {air.shape}")
        if np.any(air >= 1.0):
            raise ValueError(f"ActuatorParams.air: expected a volume fraction in [0, 1), got "
                             f"{air.tolist()}")
        check_field(self, "polytropic", low=0.0, shape=())
        check_field(self, "p_cav", low=0.0, strict=False, shape=())
        p_atm = check_field(self, "p_atm", low=0.0, shape=())
        if np.any(p_atm <= _arr(self, "p_cav")):
            raise ValueError(f"ActuatorParams.p_atm: expected above p_cav "
                             f"({_arr(self, 'p_cav').tolist()} Pa), got {p_atm.tolist()}")


#: Entrained-air volume fraction at atmospheric pressure of ``fluid("air")``: the default
#: of Simscape's isothermal-liquid and MapleSim's hydraulic fluid properties (0.5 %).
ENTRAINED_AIR = 0.005

#: The named fluids of ``with_fluid``: the thesis's constant-beta liquid, and the liquid with
#: ``ENTRAINED_AIR`` of air, which cannot pull a vacuum.
FLUIDS = ("constant", "air")


def with_fluid(params, fluid):
    """``params`` with the named fluid (``FLUIDS``): ``"constant"`` sets
    ``actuator.air`` to 0 (3.18) as printed, ``"air"`` to ``ENTRAINED_AIR``."""
    if fluid not in FLUIDS:
        raise ValueError(f"fluid: expected one of {FLUIDS}, got {fluid!r}")
    a = params.actuator
    air = np.zeros_like(np.asarray(a.A1, dtype=float))
    if fluid == "air":
        air = air + ENTRAINED_AIR
    return dataclasses.replace(params, actuator=dataclasses.replace(a, air=air))


# --- backhoe (3.23), Table 3.2 --------------------------------------------------------


@pytree_dataclass
class BackhoeParams:
    """3-link backhoe [boom, stick, bucket] in joint angles (3.23), Table 3.2, SI.

    Units decision: Table 3.2 states none. It is read in US customary units consistent
    with Table 3.1 and the printed link lengths (in): psi in lbf in s^2, phi in lbf s^2
    (so ``l * phi`` has psi's unit and the rigid-body coupling terms are of the size of the
    diagonal ones), g = 386.09 in/s^2, Coulomb friction in lbf in and viscous friction in
    lbf in s/rad. They are stored converted to SI (kg m^2, kg m, N m, N m s).

    Friction decision: with (3.23) read literally and Table 3.2's signs friction would
    inject energy. The printed Fr (delta_1 < 0, delta_2 > 0: ``-4.56 sgn - 3.814 xdot``) is
    read as the friction torque *on the link*; it is stored as positive magnitudes
    ``coulomb = -delta_{1,3,5}`` and ``viscous = delta_{2,4,6}`` and always opposes motion.

    Transmission decision: cylinders act through constant moment arms ``moment_arm``
    (m/rad): stroke ``x_i = r_i (theta_i - theta0_i)``, so FL (N) maps to joint torque
    ``r_i FL_i`` and ``xdot^T FL`` equals joint power. Defaults 6, 5, 3.5 in/rad map the
    strokes of Fig. 7.3 (a few inches) onto joint swings of about a radian.
    ``theta0`` are the joint angles at zero stroke (rad, from the horizontal, positive
    counter-clockwise), ``boom_angle`` the boom angle when the boom is locked (ch. 7).
    """

    phi: Any
    psi: Any
    coulomb: Any
    viscous: Any
    lengths: Any
    moment_arm: Any
    theta0: Any
    boom_angle: Any
    g: Any

    def _validate(self):
        for n in ("phi", "psi", "lengths", "moment_arm"):
            check_field(self, n, low=0.0, shape=(3,))
        for n in ("coulomb", "viscous"):
            check_field(self, n, low=0.0, strict=False, shape=(3,))
        check_field(self, "theta0", shape=(3,))
        check_field(self, "boom_angle", shape=())
        check_field(self, "g", low=0.0, strict=False, shape=())


@pytree_dataclass
class BoomMode:
    """One flexible mode of the locked boom (``hydrojax.plant.models.boom``): a torsional
    ``stiffness`` (N m/rad) and ``damping`` (N m s/rad) at the boom joint, between the boom
    and its locked cylinder's mount. ``boom.oil_column`` estimates them from the locked
    cylinder's trapped oil; ``boom.mode_at`` places the mode at a frequency."""

    stiffness: Any
    damping: Any

    def _validate(self):
        check_field(self, "stiffness", low=0.0, shape=())
        check_field(self, "damping", low=0.0, strict=False, shape=())


# --- smoothing widths ------------------------------------------------------------------


@pytree_dataclass
class Smoothing:
    """Widths of the smooth regularisations in ``hydrojax.numerics.smooth`` (0 = sharp model).

    ``xv`` (V) for sgn(xv), |xv| and the supply-area switch of (3.5)-(3.7); ``force`` (N)
    for the square root of (3.6) at the edge of the operating region; ``velocity``
    (rad/s, joint) for the Coulomb friction sign. Defaults are far below the signals'
    scales (xv ~ 1 V, As Ps ~ 10^4 N, joint rates ~ 0.1-1 rad/s) and the convergence to
    the sharp model as they shrink is tested.
    """

    xv: Any = 1e-3
    force: Any = 1.0
    velocity: Any = 0.02

    def _validate(self):
        for n in ("xv", "force", "velocity"):
            check_field(self, n, low=0.0, strict=False, shape=())


@pytree_dataclass
class Params:
    """Everything the teleoperator's plant needs: one pytree that flows through
    models -> teleop -> integrate -> passivity / sweep / identification. ``boom``, a
    ``BoomMode``, makes the locked boom flexible (None, the default: rigid, as chapter 7
    takes it)."""

    joystick: JoystickParams
    valve: ValveParams
    actuator: ActuatorParams
    backhoe: BackhoeParams
    smoothing: Smoothing
    boom: Any = None  # BoomMode: the locked boom's flexible mode; None: rigid (ch. 7)
    _optional = ("boom",)

    def _validate(self):
        n = _arr(self.valve, "KQ").shape[-1:]
        m = _arr(self.actuator, "A1").shape[-1:]
        if m != n:
            raise ValueError(
                f"Params.actuator: expected {n[0]} links like Params.valve, got {m[0]}"
            )
        if n != (2,):
            raise ValueError(
                "Params.valve: the boom-locked slave has 2 teleoperated links [stick, bucket]; "
                f"expected per-link arrays of shape (2,), got {n}"
            )


# --- thesis defaults ---------------------------------------------------------------------

# Table 3.1, columns in the thesis's order (bucket, stick, boom) -> ours [boom, stick, bucket]
_TABLE_3_1 = {
    "A1_in2": {"boom": 4.35, "stick": 3.14, "bucket": 3.14},
    "A2_in2": {"boom": 2.17, "stick": 1.67, "bucket": 1.67},
}
_LINKS3 = ("boom", "stick", "bucket")
_SLAVE = ("stick", "bucket")


def passifying_gain(Omega1, A1, Ps):
    """The default Gamma of ``ValveParams`` (V/(s N)): the pressure feedback ``Gamma FL`` of
    (3.17) equals a full-scale command at stall, ``Omega1 * XV_FULL_SCALE / (A1 Ps)``."""
    return (np.asarray(Omega1, dtype=float) * XV_FULL_SCALE
            / (np.asarray(A1, dtype=float) * np.asarray(Ps, dtype=float)))


def default_valve(links=_SLAVE) -> ValveParams:
    n = len(links)
    A1 = in2_to_m2([_TABLE_3_1["A1_in2"][k] for k in links])
    Ps = psi_to_pa(np.full(n, 1000.0))
    Omega1 = np.full(n, 282.0)
    return ValveParams(
        KQ=np.full(n, 1.85 * INCH),
        Omega1=Omega1,
        Omega12=np.full(n, 280.0),
        Gamma=passifying_gain(Omega1, A1, Ps),
        Ps=Ps,
    )


def default_spool(valve: ValveParams | None = None, fast_factor: float = 10.0) -> SpoolParams:
    valve = default_valve() if valve is None else valve
    w1 = np.asarray(valve.Omega1, dtype=float)
    wf = fast_factor * w1
    # passified loop: s^2 + (B/eps) s + mu B = (s + w1)(s + wf) with B = 1
    return SpoolParams(
        eps=1.0 / (w1 + wf),
        B=np.ones_like(w1),
        gamma=np.asarray(valve.Gamma, dtype=float),
        mu=w1 * wf,
        g2=np.zeros_like(w1),
    )


def default_actuator(links=_SLAVE) -> ActuatorParams:
    n = len(links)
    return ActuatorParams(
        A1=in2_to_m2([_TABLE_3_1["A1_in2"][k] for k in links]),
        A2=in2_to_m2([_TABLE_3_1["A2_in2"][k] for k in links]),
        V1=in3_to_m3(np.full(n, 30.0)),
        V2=in3_to_m3(np.full(n, 30.0)),
        beta=psi_to_pa(np.full(n, 165000.0)),
        air=np.zeros(n),
    )


#: Table 3.2 as printed (US customary reading, see BackhoeParams).
TABLE_3_2 = {
    "phi": (0.014, 0.0015, 0.128),
    "psi": (0.063, 0.5759, 4.3355),
    "delta": (-4.56, 3.814, -1.1272, 4.99, -2.33, 0.93),
    "lengths_in": (46.0, 28.0, 17.0),
}

#: Named readings of Table 3.2: the scale applied to every inertial, gravitational and
#: frictional entry (psi, phi, delta) after the US-customary conversion. One factor for all
#: three because they were identified together by one regression on one measured torque
#: (Fig. 3.7), so the table's unknown unit is a single factor; ratios such as psi/phi
#: (a length: 0.86 m for the boom) and friction/gravity do not depend on it.
#: ``"literal"``: the printed numbers, a ~5 kg (stick) / ~1 kg (bucket) arm at the
#: cylinders. ``"calibrated"`` (default): x100, chosen against the thesis's anchors
#: (holding pressures a transducer resolves, the 4th-order law stable when sampled at
#: 1 kHz, the kinematic controller's stick error near 0.5 in) and the link masses a 44-in
#: steel arm has (docs/modelling.md, "Reading Table 3.2").
READINGS = {"literal": 1.0, "calibrated": 100.0}
DEFAULT_READING = "calibrated"


def check_reading(reading, where="reading"):
    if reading not in READINGS:
        raise ValueError(f"{where}: expected one of {tuple(READINGS)}, got {reading!r}")
    return READINGS[reading]


def default_backhoe(reading: str = DEFAULT_READING) -> BackhoeParams:
    """Table 3.2 in SI under the named ``reading`` (``READINGS``)."""
    k = check_reading(reading, "default_backhoe: reading")
    d = TABLE_3_2["delta"]
    return BackhoeParams(
        phi=np.asarray(TABLE_3_2["phi"]) * LBF * k,  # lbf s^2 -> kg m
        psi=np.asarray(TABLE_3_2["psi"]) * LBF_IN * k,  # lbf in s^2 -> kg m^2
        coulomb=-np.asarray(d[0::2]) * LBF_IN * k,  # lbf in -> N m, magnitude
        viscous=np.asarray(d[1::2]) * LBF_IN * k,  # lbf in s -> N m s
        lengths=in_to_m(TABLE_3_2["lengths_in"]),
        moment_arm=in_to_m([6.0, 5.0, 3.5]),
        theta0=np.array([0.0, -2.4, -2.0]),
        boom_angle=np.asarray(0.45),
        g=np.asarray(G_STANDARD),
    )


def default_params(reading: str = DEFAULT_READING) -> Params:
    """Tables 3.1-3.2 with the documented decisions, for the boom-locked 2-DOF slave.

    ``reading`` names the reading of Table 3.2 (``READINGS``): ``"calibrated"`` (default,
    the thesis's backhoe at its real scale) or ``"literal"`` (the printed numbers)."""
    runtime.require_x64("hydrojax.default_params")
    return Params(
        joystick=JoystickParams(),
        valve=default_valve(),
        actuator=default_actuator(),
        backhoe=default_backhoe(reading),
        smoothing=Smoothing(),
    )


def sharp(params: Params) -> Params:
    """The same parameters with every smoothing width 0 (the sharp model)."""
    return dataclasses.replace(params, smoothing=Smoothing(xv=0.0, force=0.0, velocity=0.0))
