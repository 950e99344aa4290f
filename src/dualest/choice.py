"""Settings chosen from the training data instead of given.

A field that may be either a value or "choose it" takes a value or a :class:`LeaveOneOut`:
an explicit object, never a sentinel string inside a typed field.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Callable, Literal, Mapping

import numpy as np

from .errors import ConfigError, SelectionWarning

CRITERIA = ("one-step", "filter", "reconstruction")


@dataclass(frozen=True)
class LeaveOneOut:
    """Choose a setting from ``grid`` by leave-one-parameter-out on the training trajectories.

    For each interior training parameter, the model fitted without its trajectory is scored on
    it, and the candidate with the lowest mean score wins.  ``criterion`` says what is scored:
    ``"one-step"`` the relative one-step prediction error of the reduced model, ``"filter"`` the
    second-half relative MSE of the known-p Kalman filter on that trajectory's simulated sensor
    readings (what the estimators do), ``"reconstruction"`` the expected reconstruction error of a
    lift.  An empty ``grid`` means the default grid of the setting it is given for.
    """

    grid: tuple = ()
    criterion: Literal["one-step", "filter", "reconstruction"] = "one-step"

    def __post_init__(self):
        if self.criterion not in CRITERIA:
            raise ConfigError(f"LeaveOneOut criterion must be one of {CRITERIA}, got {self.criterion!r}")
        object.__setattr__(self, "grid", tuple(self.grid))

    def candidates(self, default) -> tuple:
        return self.grid or tuple(default)


def is_choice(v) -> bool:
    return isinstance(v, LeaveOneOut)


# --- Is a choice pushed against its grid, or barely told apart from the others? -------------------------

WEAK_TOLERANCE = 0.05
"""Relative score spread at or below which a choice is *weakly determined*: every candidate's
leave-one-parameter-out score lies within 5% of the best.  Those scores average over a few held-out
training parameters and, for the filter criterion, one draw of simulated sensor noise: on the Burgers
quick study (recommended recipe) a ridge's score changes by 28% between the noise draws of seeds 0-3,
and ridges within 0.1% of each other swap places (1e-10, 1e-8 and 1e-6 chosen), while the gaps that
decide there are larger (7% from the floor to 1e-5, 2.4x to 1e-4).  A fixed constant, not a setting:
it decides what a note says, never what is chosen."""

MAX_EXTENSIONS = 4
"""How many values a geometric grid (the ridge's) is extended by beyond the edge its best lies on: two
decades for the default ridge grid's half-decade steps.  A criterion still falling after that has no
optimum the data show (it keeps improving as the ridge vanishes or grows), and that is what the warning
then says."""

FLAT_TOLERANCE = 1e-3
"""Relative gain of an edge value on its neighbour at or below which the criterion has levelled off
there: one more geometric step would change the score by less than 0.1%.  The ridge's leave-one-out
scores approach a floor as the ridge vanishes on data that need none (the Burgers quick study's filter
error: 4e-7 relative between 1e-10 and 10^-9.5); extending there would move the ridge without changing
what it does."""


@dataclass(frozen=True)
class Assessment:
    """Where a chosen setting lies on the grid it was chosen from.

    ``chosen``: the value chosen; ``at_edge``: ``"low"`` or ``"high"`` when it is the smallest or largest
    candidate of an ordered grid (``None`` when interior or the grid is not ordered); ``spread``: the
    relative score spread ``(worst - best) / best`` over all candidates (``inf`` if one diverged);
    ``note``: one sentence saying what is worth knowing (``None``: nothing); ``warn``: whether the note
    is a :class:`~dualest.errors.SelectionWarning` (a choice the grid may have constrained) rather than
    information only.
    """

    chosen: object
    at_edge: Literal["low", "high"] | None
    spread: float
    note: str | None = None
    warn: bool = False

    @property
    def weak(self) -> bool:
        """Every candidate scored within :data:`WEAK_TOLERANCE` of the best."""
        return self.spread <= WEAK_TOLERANCE


def _fmt(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (float, np.floating)):
        return f"{float(v):.3g}"
    return str(v)


def _pct(g: float) -> str:
    """A relative difference as read: ``"1.5%"``, ``"4e-05%"``, ``"12 times"`` (for ``1 + g``)."""
    if not np.isfinite(g):
        return "infinitely"
    return f"{100 * g:.2g}%" if g < 1 else f"{1 + g:.3g} times"


def spread(scores: Mapping) -> float:
    """``(worst - best) / |best|`` of ``scores``' values (0 for fewer than two; ``inf`` if one is not finite)."""
    v = np.asarray(list(scores.values()), dtype=float)
    if len(v) < 2:
        return 0.0
    if not np.all(np.isfinite(v)):
        return float("inf")
    best, worst = float(v.min()), float(v.max())
    if best == 0.0:
        return 0.0 if worst == 0.0 else float("inf")
    return (worst - best) / abs(best)


def assess(setting: str, scores: Mapping, chosen=None, *, ordered: bool = True, detail: str = "",
           warn_edge: bool = True) -> Assessment:
    """How well ``scores`` (candidate -> score, lower is better; the candidates are the grid) determine
    ``chosen`` (default: the first best-scoring candidate).

    On an ``ordered`` grid (numbers) a choice at its smallest or largest candidate is at an edge: the
    best may lie beyond what was tried; that note warns when ``warn_edge`` and the choice is not weakly
    determined.  A spread of at most :data:`WEAK_TOLERANCE` between the best and *every* other candidate
    is noted as weak determination, for information only: any candidate does about as well, so the
    results do not depend on which was taken (the best and the runner-up alone would flag every smooth
    minimum on a fine grid).  ``detail`` is appended to a note.
    """
    if chosen is None:
        chosen = min(scores, key=scores.get)
    s = spread(scores)
    vals = sorted(scores) if ordered else list(scores)
    edge = None
    if ordered and len(vals) >= 2:
        edge = "low" if chosen == vals[0] else "high" if chosen == vals[-1] else None
    parts = []
    grid = (f"{_fmt(vals[0])} .. {_fmt(vals[-1])} ({len(vals)} values)" if ordered
            else ", ".join(_fmt(v) for v in vals))
    if edge is not None:
        parts.append(f"{_fmt(chosen)} is at the {edge} edge of the grid tried, {grid}")
    if len(vals) >= 2 and s <= WEAK_TOLERANCE:
        lead = "weakly determined" if parts else f"{_fmt(chosen)} is weakly determined on the grid {grid}"
        parts.append(f"{lead}: every candidate's score is within {_pct(s)} of the best (tolerance "
                     f"{WEAK_TOLERANCE:.0%})")
    if detail:
        parts.append(detail)
    note = f"{setting}: " + "; ".join(parts) if (edge is not None or s <= WEAK_TOLERANCE) and len(vals) >= 2 else None
    if note is None and detail:
        note = f"{setting}: {_fmt(chosen)}, {detail}"
    return Assessment(chosen, edge, s, note, bool(edge is not None and warn_edge and s > WEAK_TOLERANCE))


def _edge_gain(scores: Mapping, chosen) -> float:
    """How much better the edge value ``chosen`` scores than its inner neighbour on the ordered grid, relative
    to its own score (``inf`` when the neighbour diverged or the edge scores 0)."""
    vals = sorted(scores)
    nb = vals[1] if chosen == vals[0] else vals[-2]
    best, other = float(scores[chosen]), float(scores[nb])
    if not np.isfinite(other) or best == 0.0:
        return float("inf")
    return (other - best) / abs(best)


def extend_geometric(scores: dict, score: Callable[[float], float], max_extensions: int = MAX_EXTENSIONS) -> list:
    """While the best of ``scores`` (candidate -> score of a positive ordered grid, lower is better) is at an
    edge and still falling there, score one more value beyond it by the same geometric step as the edge's
    two values (the grid's ratio there), at most ``max_extensions`` in all, so the choice is interior when
    it can be.  It stops when a new value does not score better (the best is then interior; a score of
    ``inf``, a diverged filter, is worse), or when the edge gains at most :data:`FLAT_TOLERANCE` on its
    neighbour (the criterion has levelled off: further values would change the score by less), or at an
    edge at 0 (no smaller value of a non-negative setting exists).  Adds the new values to ``scores``
    (after the grid's) and returns them."""
    added = []
    while len(added) < max_extensions and len(scores) >= 2:
        vals = sorted(scores)
        best = min(scores, key=scores.get)
        if best not in (vals[0], vals[-1]) or _edge_gain(scores, best) <= FLAT_TOLERANCE:
            break
        if best == vals[0] and vals[0] > 0:
            new = vals[0] * (vals[0] / vals[1])
        elif best == vals[-1] and vals[-2] > 0:
            new = vals[-1] * (vals[-1] / vals[-2])
        else:
            break
        scores[new] = float(score(new))
        added.append(new)
    return added


def assess_extended(setting: str, scores: Mapping, chosen, grid, added, *, explicit: bool = False) -> Assessment:
    """:func:`assess` of a choice on ``grid`` extended by ``added`` (:func:`extend_geometric`).  The note says
    how the grid was extended, and that it was the caller's grid (``explicit``).  A choice still at an
    edge, its criterion still falling there, warns: the best value may lie beyond what was tried.  An
    edge where the criterion has levelled off (a value beyond it would score about the same; at the low
    edge: the setting is not needed, e.g. no ridge is), or a low edge at 0, is a note only."""
    detail = ""
    if added:
        whose = "the grid given" if explicit else "the default grid"
        side = "below" if added[0] < min(float(v) for v in grid) else "above"
        steps = f"{len(added)} geometric step{'s' if len(added) > 1 else ''}"
        detail = f"{whose} was extended {side} its edge by {steps} (to {_fmt(added[-1])})"
        if chosen != added[-1]:
            detail += f", and the best, {_fmt(chosen)}, is interior"
    a = assess(setting, scores, chosen, ordered=True)
    warn = a.at_edge is not None
    if a.at_edge is not None:
        gain = _edge_gain(scores, chosen)
        if a.at_edge == "low" and chosen == 0.0:
            detail = "; ".join(filter(None, [detail, "0: nothing lies below it"]))
            warn = False
        elif gain <= FLAT_TOLERANCE:
            detail = "; ".join(filter(None, [detail, f"the criterion has levelled off there (the neighbour's score "
                                                     f"is {_pct(gain)} higher, at most {FLAT_TOLERANCE:.1%})"]))
            warn = False
        else:
            falling = f"still falling there (the neighbour's score is {_pct(gain)} higher)"
            falling += ", after the most extensions allowed" if added else ""
            detail = "; ".join(filter(None, [detail, falling]))
    a = assess(setting, scores, chosen, ordered=True, detail=detail)
    return Assessment(a.chosen, a.at_edge, a.spread, a.note, warn)


def search_geometric(setting: str, grid, score: Callable[[float], float], *, explicit: bool = False,
                     max_extensions: int = MAX_EXTENSIONS) -> tuple[dict, Assessment]:
    """Score every value of the positive ordered ``grid`` by ``score``, extend it beyond an edge the best lies
    on (:func:`extend_geometric`) and assess the choice (:func:`assess_extended`).  Returns the scores
    (candidate -> score, the grid's order then the extensions') and the assessment."""
    scores: dict = {}
    for v in grid:
        scores[float(v)] = float(score(float(v)))
    added = extend_geometric(scores, score, max_extensions)
    best = min(scores, key=scores.get)
    return scores, assess_extended(setting, scores, best, grid, added, explicit=explicit)


def within_one_se(errors: Mapping):
    """The largest candidate whose error is within one standard error of the best's: ``errors`` maps each candidate
    (ordered numbers) to its errors on the same held-out cases (positive; ``inf`` where it failed), the best is the
    one of lowest mean error, and a candidate is within when the mean of its log-ratios to the best over the cases
    is at most their standard error.  Returns ``(chosen, best)``, or ``None`` for fewer than two cases (one case has
    no spread to tell a difference from chance by) or no finite best.

    The one-standard-error rule (Hastie, Tibshirani and Friedman, *Elements of Statistical Learning*, 7.10) with
    "largest" as the cautious side: it is for a setting whose criterion cannot see what a larger value buys (the
    process noise's scale: the known-p filter's error does not see the adaptive filters' confidence in p).  The
    ratios are paired, so what the cases share cancels, and logged, so a case of large errors does not outweigh the
    others."""
    means = {k: float(np.mean(v)) for k, v in errors.items()}
    best = min(means, key=means.get)
    n = len(np.atleast_1d(errors[best]))
    if n < 2 or not np.isfinite(means[best]):
        return None
    ok = []
    with np.errstate(all="ignore"):
        for k, v in errors.items():
            d = np.log(np.asarray(v, dtype=float)) - np.log(np.asarray(errors[best], dtype=float))
            if np.all(np.isfinite(d)) and float(np.mean(d)) <= float(np.std(d, ddof=1) / np.sqrt(n)):
                ok.append(k)
    return max(ok), best


def issue(assessments) -> list[str]:
    """The notes of ``assessments`` (skipping ``None``s), each warning that warns also issued as a
    :class:`~dualest.errors.SelectionWarning`."""
    notes = []
    for a in assessments:
        if a is None or a.note is None:
            continue
        notes.append(a.note)
        if a.warn:
            warnings.warn(SelectionWarning(a.note), stacklevel=3)
    return notes
