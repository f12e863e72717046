"""The catalogue of coupling variables: name, shape, unit and sign, fixed once.

Every solver, in any language, MUST use these names, shapes, units and signs
for the variables it exchanges through the master (PROTOCOL.md §6). The
vocabulary is the paper's (Olivier et al., §3, Eqs. 3a-5b): the *upper*
subsystem (vehicle/track, EASYDYN) owns the sleepers, the *lower* subsystem
(soil, ABAQUS) owns the ground surface under them; the ballast element is the
coupling element between the two.

Conventions, for every variable:

* vertical displacement and velocity: metres and metres per second,
  **positive upward**, measured from the static-equilibrium state of step 0
  (the soil never sees the static weight);
* ballast force: newtons, the force the ballast exerts **on the lower
  subsystem**, **positive downward** (compression of the ballast is positive),
  dynamic part only;
* ``n`` is the number of coupling points (coupling-zone sleepers / rigid
  surfaces), agreed between both solvers at ``configure``.

Who computes what (PROTOCOL.md §6, the table of sign and ownership): the lower
subsystem computes ``ground_motion``, the upper ``sleeper_motion``. The ballast
element belongs to the upper in X-T: it computes ``ballast_force``
f = k_b (q_g - q_s) + d_b (q_g' - q_s') with the ground motion it received and the
lower applies f downward. In X-X each side owns a copy: the upper reports its f as
``ballast_force``, the lower its own, computed with the sleeper motion it received,
as ``soil_ballast_force``; both are monitored there.

The two-mass oscillator uses the same vocabulary: mass 1 plays the sleeper
(upper, owns the coupling spring in X-T), mass 2 plays the ground (lower).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["VARIABLES", "Variable", "variable_shape"]


@dataclass(frozen=True)
class Variable:
    """One exchanged quantity.

    ``per_point`` is the trailing shape per coupling point: ``()`` for a scalar
    per point (array shape ``(n,)``), ``(2,)`` for a [value, rate] pair (array
    shape ``(n, 2)``).
    """

    name: str
    per_point: tuple[int, ...]
    unit: str
    sign: str
    description: str


VARIABLES: dict[str, Variable] = {
    v.name: v
    for v in (
        Variable(
            "ground_motion",
            (2,),
            "m, m/s",
            "positive upward, relative to static equilibrium",
            "[q_g, dq_g/dt] of each rigid surface's centre point (paper Eq. 3a, 5a); "
            "lower -> upper, both coupling types",
        ),
        Variable(
            "sleeper_motion",
            (2,),
            "m, m/s",
            "positive upward, relative to static equilibrium",
            "[q_s, dq_s/dt] of each coupling-zone sleeper (paper Eq. 5b); upper -> lower, X-X",
        ),
        Variable(
            "ballast_force",
            (),
            "N",
            "force on the lower subsystem, positive downward (compression), dynamic part",
            "f_s/g of each coupling ballast element as computed by the upper subsystem "
            "(paper Eq. 3b, 4); upper -> lower, X-T; also reported by the upper in X-X",
        ),
        Variable(
            "soil_ballast_force",
            (),
            "N",
            "force on the lower subsystem, positive downward (compression), dynamic part",
            "the lower subsystem's own copy of the ballast force in X-X (paper Fig. 8); "
            "monitored, never an input",
        ),
    )
}


def variable_shape(name: str, n: int) -> tuple[int, ...]:
    """Array shape of variable ``name`` for ``n`` coupling points."""
    return (n, *VARIABLES[name].per_point)
