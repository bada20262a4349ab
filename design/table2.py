"""Table 2 of Zhang et al. 2019 with our model: gamma for (mu, Q_max, tau).

gamma0 is the optimum of the PDT LMIs at each mu (Corollary 1, eq. 17, step 1 of our
two-step design in :mod:`design.synthesis`: minimum gamma0 under the gain cap, like the
paper's "optimal gamma0"), beta from Lemma 2 / Remark 6 (:func:`design.dwell.beta`) at
(mu, Q_max, tau), gamma = beta gamma0. The certified design's gamma0 (step 2, a factor 1.2
above the optimum, the one with bounded gains) and its gamma are reported beside.

The paper gives no alpha for this table; with its simulation value 0.005 none of the tau
values meets the dwell-time bound, and its numbers are consistent with alpha of about 0.2
(MODEL.md section 4), which we use.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from design.dwell import beta, dwell_time_bounds
from design.lpv import LPVModel
from design.synthesis import SynthesisError, default_settings, synthesize
from interfaces.partitions import PartitionSet
from plant_sim.params import VehicleParams

TABLE2_ALPHA = 0.2
"""alpha used for Table 2 (not given by the paper; MODEL.md section 4)."""

PAPER_TABLE2: tuple[tuple[float, int, float, float], ...] = (
    (1.22, 3, 25.86, 2.80),
    (1.15, 3, 25.86, 2.28),
    (1.10, 3, 25.86, 1.94),
    (1.10, 4, 25.86, 2.17),
    (1.10, 5, 25.86, 2.43),
    (1.10, 5, 33.77, 2.40),
    (1.10, 5, 40.12, 2.38),
)
"""(mu, Q_max, tau_s, gamma) of the paper's Table 2."""


@dataclass(frozen=True)
class Table2Row:
    """One row: the paper's parameters, our gamma0 (optimum), beta, gamma, the paper's gamma,
    and the certified bounded-gain design's gamma0 and gamma."""

    mu: float
    q_max: int
    tau_s: float
    alpha: float
    dwell_bound_s: float
    gamma0: float | None
    beta: float
    gamma: float | None
    paper_gamma: float
    gamma0_design: float | None
    gamma_design: float | None
    refused: str | None = None
    """Why the design of this mu was refused (None: certified); the gammas are then None."""

    def to_json(self) -> dict[str, Any]:
        """JSON-ready row."""
        return dataclasses.asdict(self)


def table2(
    *, vehicle: VehicleParams, partitions: PartitionSet, lpv: LPVModel, alpha: float = TABLE2_ALPHA,
    rows: tuple[tuple[float, int, float, float], ...] = PAPER_TABLE2,
    progress: Callable[[str], None] | None = None, formulation: str = "paper",
) -> list[Table2Row]:
    """Reproduce Table 2: one certified PDT design per distinct mu, beta per row.

    ``formulation="paper"`` (default) is the paper's LMIs alone, what its Table 2 measures;
    ``"region"`` the saturation-aware designs of :mod:`design.synthesis` (a mu whose design is
    refused gives rows with ``refused`` set and no gammas).
    """
    say = progress if progress is not None else (lambda _m: None)
    n = partitions.n_modes
    designs: dict[float, tuple[float, float] | str] = {}
    out: list[Table2Row] = []
    for mu, q_max, tau, paper_gamma in rows:
        if mu not in designs:
            say(f"PDT design at alpha = {alpha:g}, mu = {mu:g}")
            s = default_settings("pdt", n, formulation=formulation, alpha=(alpha,) * n, mu=(mu,) * n, q_max=q_max,
                                 dwell_time_s=(tau,) * n)
            try:
                res = synthesize(vehicle=vehicle, partitions=partitions, settings=s, lpv=lpv, progress=say)
                assert res.step1 is not None  # the two-step formulations only
                designs[mu] = (res.step1.gamma0, res.artifact.gamma0)
            except SynthesisError as exc:
                if formulation == "paper":
                    raise
                designs[mu] = str(exc)
        alphas, mus = (alpha,) * n, (mu,) * n
        b = beta(alphas, mus, q_max, tau)
        bound = dwell_time_bounds(alphas, mus, q_max)[0]
        got = designs[mu]
        if isinstance(got, str):
            out.append(Table2Row(mu=mu, q_max=q_max, tau_s=tau, alpha=alpha, dwell_bound_s=bound, gamma0=None, beta=b,
                                 gamma=None, paper_gamma=paper_gamma, gamma0_design=None, gamma_design=None,
                                 refused=got))
            continue
        g0_opt, g0_design = got
        out.append(Table2Row(
            mu=mu, q_max=q_max, tau_s=tau, alpha=alpha, dwell_bound_s=bound,
            gamma0=g0_opt, beta=b, gamma=b * g0_opt, paper_gamma=paper_gamma,
            gamma0_design=g0_design, gamma_design=b * g0_design,
        ))
    return out
