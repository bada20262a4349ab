"""The paper's Appendix A polynomials and their comparison with our LPV fit.

Zhang et al. (2019), Appendix A, gives every non-trivial entry of A(V, H) and B(V, H)
of eq. (2) as p(V, H) = c0 + c1 V + c2 V^2 + c3 H + c4 V H. The paper's text was
extracted from a PDF (``shared/seed/000_304bffbb30fff0cd.txt``, lines 239-327) and the
polynomials are scattered and partly permuted there. This module holds our
transcription, with the resolutions of MODEL.md section 1:

* the H and VH terms of a31, a32 and a51 are printed apart from their polynomials;
  the assignment consistent with the physics is a31 <- (-2.9661e-13 H + 2.4873e-17 VH),
  a32 <- (+1.7817e-12 H - 1.589e-16 VH), a51 <- (+1.1743e-10 H - 1.4129e-14 VH);
* the H and VH terms of a22 (-1.0292e-7 H + 1.2413e-11 VH), a23 (... - 5.4828e-7 VH)
  and a33 (-5.7995e-8 H + 3.396e-10 VH) are split across lines of the text and
  re-joined here (each reproduces our trim Jacobian to a few per cent, which the
  other assignments do not);
* a52's H and VH terms are not recoverable (the text holds one more stray fragment,
  "+ 2.3325e-10 H - 2.8086e-12 VH", a near-copy of a21's tail; with it a52 is off by
  two orders of magnitude), so a52 is not compared;
* b1j is the phi column and b2j the delta_e column of B, j the state row (the text
  prints B transposed: rows [0 b12 b13 0 b15 0 0 0 0] and [0 b22 b23 0 b25 0 0 0 0]).

Entry names follow the paper: a_rc is A[r-1, c-1] (1-based row r, column c).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from design.lpv import TERM_NAMES, LPVModel
from interfaces.arrays import FloatArray
from interfaces.envelope import DEFAULT_ENVELOPE, Envelope

Coefficients = tuple[float, float, float, float, float]

PAPER_COEFFICIENTS: dict[str, Coefficients] = {
    # name: (c0, c1 [V], c2 [V^2], c3 [H], c4 [V H]), Zhang et al. 2019, App. A;
    # the comment gives the line(s) of shared/seed/000_304bffbb30fff0cd.txt holding the terms
    "a21": (-0.0014, 1.4985e-07, 6.2174e-12, 2.3325e-8, -2.8086e-12),  # ll. 253-254
    "a22": (0.0035, -2.5161e-07, -4.197e-11, -1.0292e-7, 1.2413e-11),  # ll. 326 + 257
    "a23": (-264.0, 0.0444, 7.8961e-7, 0.003, -5.4828e-7),  # ll. 326 + 321
    "a24": (-32.2171, -1.1574e-11, 1.5019e-16, 3.0433e-6, -9.8309e-17),  # ll. 279-280
    "a31": (5.1542e-7, -5.5967e-11, 1.9736e-15, -2.9661e-13, 2.4873e-17),  # ll. 322 + 306 (MODEL.md)
    "a32": (-4.8794e-6, 7.1280e-10, -2.9041e-14, 1.7817e-12, -1.589e-16),  # ll. 282 + 303 (MODEL.md)
    "a33": (0.0019, -3.7193e-05, -2.4197e-11, -5.7995e-8, 3.396e-10),  # ll. 285 + 299
    "a51": (-7.01e-6, 7.5283e-10, 3.1305e-14, 1.1743e-10, -1.4129e-14),  # ll. 285 + 304 (MODEL.md)
    "a53": (-9.5943, 0.0023, 3.003e-8, 1.1295e-4, -2.5707e-8),  # ll. 287-288
    "a73": (3.8648e3, -0.0018, 3.9195e-6, 0.0147, -1.0471e-6),  # ll. 316-317
    "a93": (5.4043e3, 0.0063, -1.4049e-5, -0.0528, 3.753e-6),  # ll. 239-240
    "b12": (-8.4028, -1.1909e-04, 1.6472e-7, 6.2042e-4, -4.3694e-8),  # ll. 240-241
    "b13": (0.0012, 1.8044e-09, -9.5212e-12, -2.6527e-8, 2.2882e-12),  # ll. 245-246
    "b15": (-0.0448, -4.7503e-07, 8.3781e-10, 3.1552e-6, -2.2321e-10),  # ll. 249-250
    "b22": (110.51, -0.0246, -4.0854e-7, -0.0015, 2.9589e-7),  # ll. 241-243
    "b23": (1.1024e-7, -6.047e-06, 3.2755e-16, -9.3102e-13, 5.4263e-11),  # ll. 247 + 249
    "b25": (6.7981, -0.0015, -2.007e-8, -7.5535e-5, 1.6857e-8),  # ll. 250-251
}
"""Appendix A polynomials in the paper's raw form (order of :data:`design.lpv.TERM_NAMES`)."""

PAPER_PARTIAL: dict[str, tuple[float, float, float]] = {
    "a52": (1.7812e-5, -1.2672e-09, -2.11314e-12),  # l. 300; the stray tail on l. 286 does not fit
}
"""Entries of which only (c0, c1, c2) survive in the text; not compared."""

DEFAULT_TOLERANCE = 0.10
"""Relative difference up to which an entry counts as agreeing (10 %)."""


def entry_index(name: str) -> tuple[str, int, int]:
    """Matrix and 0-based (row, column) of a paper entry name.

    Parameters
    ----------
    name : str
        ``a<r><c>`` (A[r-1, c-1]) or ``b<i><j>`` (B[j-1, i-1]: i = 1 phi, i = 2 delta_e).

    Returns
    -------
    tuple
        ``("a" | "b", row, column)``.
    """
    if len(name) != 3 or name[0] not in "ab" or not name[1:].isdigit():
        raise ValueError(f"not an Appendix A entry name: {name!r}")
    first, second = int(name[1]), int(name[2])
    if name[0] == "a":
        return "a", first - 1, second - 1
    return "b", second - 1, first - 1


def entry_name(matrix: str, row: int, col: int) -> str:
    """The paper's name of A[row, col] (``matrix="a"``) or B[row, col] (``matrix="b"``)."""
    if matrix == "a":
        return f"a{row + 1}{col + 1}"
    if matrix == "b":
        return f"b{col + 1}{row + 1}"
    raise ValueError(f"matrix must be 'a' or 'b', got {matrix!r}")


def paper_value(name: str, velocity_ftps: float, altitude_ft: float) -> float:
    """Evaluate one Appendix A polynomial at (V, H)."""
    c0, c1, c2, c3, c4 = PAPER_COEFFICIENTS[name]
    v, h = velocity_ftps, altitude_ft
    return c0 + c1 * v + c2 * v * v + c3 * h + c4 * v * h


def comparison_points(envelope: Envelope = DEFAULT_ENVELOPE) -> list[tuple[float, float]]:
    """The four envelope corners and its centre, as (V, H)."""
    e = envelope
    return [
        (e.velocity_min_ftps, e.altitude_min_ft), (e.velocity_min_ftps, e.altitude_max_ft),
        (e.velocity_max_ftps, e.altitude_min_ft), (e.velocity_max_ftps, e.altitude_max_ft),
        (0.5 * (e.velocity_min_ftps + e.velocity_max_ftps), 0.5 * (e.altitude_min_ft + e.altitude_max_ft)),
    ]


@dataclass(frozen=True)
class EntryComparison:
    """One Appendix A entry against our fit at the comparison points.

    Attributes
    ----------
    name : str
        Paper entry name.
    ours, paper : ndarray, shape (n_points,)
        Our fitted value and the paper's polynomial at each point.
    relative_difference : ndarray, shape (n_points,)
        |ours - paper| / |paper|.
    """

    name: str
    ours: FloatArray
    paper: FloatArray
    relative_difference: FloatArray

    @property
    def worst_relative_difference(self) -> float:
        """Largest relative difference over the points."""
        return float(np.max(self.relative_difference))


@dataclass(frozen=True)
class AppendixComparison:
    """Our LPV fit against the paper's Appendix A at the envelope corners and centre."""

    points: list[tuple[float, float]]
    entries: list[EntryComparison]
    tolerance: float

    def agreeing(self) -> list[str]:
        """Entries whose worst relative difference is within the tolerance."""
        return [e.name for e in self.entries if e.worst_relative_difference <= self.tolerance]

    def disagreeing(self) -> list[str]:
        """Entries beyond the tolerance at some point."""
        return [e.name for e in self.entries if e.worst_relative_difference > self.tolerance]

    def to_json(self) -> dict[str, Any]:
        """JSON-ready report."""
        return {
            "source": "Zhang et al. 2019, Appendix A (with MODEL.md's fixes, see design/appendix_a.py)",
            "points": [{"velocity_ftps": v, "altitude_ft": h} for v, h in self.points],
            "tolerance_relative": self.tolerance,
            "entries": {
                e.name: {
                    "ours": [float(x) for x in e.ours],
                    "paper": [float(x) for x in e.paper],
                    "relative_difference": [float(x) for x in e.relative_difference],
                    "worst_relative_difference": e.worst_relative_difference,
                    "agree": e.worst_relative_difference <= self.tolerance,
                }
                for e in self.entries
            },
            "agree": self.agreeing(),
            "disagree": self.disagreeing(),
            "not_compared": {name: "H and VH terms not recoverable from the paper's text" for name in PAPER_PARTIAL},
        }


def compare_with_paper(
    lpv: LPVModel, *, points: list[tuple[float, float]] | None = None, tolerance: float = DEFAULT_TOLERANCE,
) -> AppendixComparison:
    """Compare our fitted A(V, H), B(V, H) with the paper's Appendix A.

    Parameters
    ----------
    lpv : LPVModel
        Our fit (paper eq. 2 in the form of App. A).
    points : list of (V, H), optional
        Where to compare; default the four envelope corners and the centre.
    tolerance : float
        Relative difference up to which an entry agrees.

    Returns
    -------
    AppendixComparison
    """
    pts = points if points is not None else comparison_points()
    evaluated = [lpv.evaluate(v, h) for v, h in pts]
    entries = []
    for name in PAPER_COEFFICIENTS:
        matrix, row, col = entry_index(name)
        ours = np.array([(a if matrix == "a" else b)[row, col] for a, b in evaluated])
        paper = np.array([paper_value(name, v, h) for v, h in pts])
        rel = np.abs(ours - paper) / np.abs(paper)
        entries.append(EntryComparison(name, ours, paper, rel))
    return AppendixComparison(list(pts), entries, tolerance)


def markdown_table(cmp: AppendixComparison) -> str:
    """The comparison as a Markdown table (values at the centre, worst difference over all points)."""
    centre = len(cmp.points) - 1
    v, h = cmp.points[centre]
    lines = [
        f"| entry | ours at ({v:g} ft/s, {h:g} ft) | paper there | worst rel. diff. (5 points) | "
        f"within {cmp.tolerance:.0%} |",
        "|---|---|---|---|---|",
    ]
    for e in cmp.entries:
        ok = "yes" if e.worst_relative_difference <= cmp.tolerance else "no"
        lines.append(
            f"| {e.name} | {e.ours[centre]:.5g} | {e.paper[centre]:.5g} | "
            f"{e.worst_relative_difference:.1%} | {ok} |"
        )
    for name in PAPER_PARTIAL:
        lines.append(f"| {name} | - | - | not compared (H, VH terms unrecoverable) | - |")
    return "\n".join(lines)


__all__ = [
    "DEFAULT_TOLERANCE", "PAPER_COEFFICIENTS", "PAPER_PARTIAL", "TERM_NAMES", "AppendixComparison",
    "EntryComparison", "compare_with_paper", "comparison_points", "entry_index", "entry_name",
    "markdown_table", "paper_value",
]
