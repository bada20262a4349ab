"""The measured region of attraction of a design on the nonlinear saturated plant (``hsv design roa``).

:mod:`~hsv.roa.flight` flies batches of offset starts with the batched law (the rule),
:mod:`~hsv.roa.region` measures the region (bisection per axis, certified boundary, map),
:mod:`~hsv.roa.cli` is the command. Offline analysis that flies the law: it sits above the
design chain and the flight controller, beside ``hsv sim``.
"""
