"""The shield's named tolerances, shared by the batched rules (``shield.core``, ``shield.qp``,
``shield.monitors``) and their compiled one-row twins (``shield.fast``)."""

BOX_TOL = 1e-9  # a control within this of the box counts as inside it
BELIEF_TOL = 1e-9  # belief entries down to -BELIEF_TOL count as non-negative
BELIEF_SUM_TOL = 1e-6  # each hypothesis family's belief sums to 1 within this
GEOMETRY_TOL = 1e-12  # the blend QP's geometry: on-the-half-space, feasibility and distance ties
