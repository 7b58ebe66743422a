"""Numerical passivity verification (``hydrojax verify``; docs/passivity.md).

* ``ledger``: energy ledger of a run (ports, storages, dissipation, closure residuals) and
  the ``Record`` (t, ∫s, W) the inequality is judged on;
* ``verdict``: passive / nearly-passive / violation / numerical-leak, with an error budget
  measured by step refinement;
* ``verify``: the closed loop end to end, batched over ρ;
* ``certificate``: max of dW/dt − s over vmapped random (state, input) samples;
* ``adversary``: optax-optimised bounded, band-limited inputs that try to break it;
* ``interconnection``: the interconnection lemma (2.3) on cascades of passive two-ports;
* ``lti``: linearisation and python-control's ``ispassive`` (optional dependency).
"""

from hydrojax.passivity import adversary, certificate, interconnection, ledger, verdict, verify
from hydrojax.passivity.adversary import adversary as falsify
from hydrojax.passivity.certificate import certificate as pointwise_certificate
from hydrojax.passivity.ledger import Record, energy_ledger, record
from hydrojax.passivity.verdict import VERDICTS, Verdict, assess

__all__ = ["Record", "VERDICTS", "Verdict", "adversary", "assess", "certificate",
           "energy_ledger", "falsify", "interconnection", "ledger", "pointwise_certificate",
           "record", "verdict", "verify"]
