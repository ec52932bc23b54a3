"""Leave-one-trial-out model selection: choose tuned parameters on the other trials, score the
held-out one (development and benchmarks only).

The machinery works on a score matrix ``scores[c, t]``: the error (lower is better, any unit) of
candidate parameter set ``c`` on trial ``t``. Every candidate is run on every trial once; the
leave-one-trial-out split then only reads the matrix:

- for each trial ``k``: the candidate with the lowest mean score over the *other* trials
  (:func:`best_on`), and its score on trial ``k`` (the held-out figure);
- the column of trial ``k`` is never read when trial ``k``'s parameters are chosen.

A candidate that fails on a trial (non-finite score) is never chosen by a training set that
contains that trial. Ties go to the candidate listed first (so put today's defaults first).

    >>> cands = grid({"tau_mag": [9.0, 15.0], "tau_acc": [3.0]})
    >>> scores = score_matrix(cands, trials, lambda c, tr: run_and_score(tr, **c))
    >>> res = leave_one_trial_out(scores)
    >>> res.held_out, [cands[i] for i in res.chosen]
"""

from __future__ import annotations

import itertools
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["grid", "score_matrix", "best_on", "LotoResult", "leave_one_trial_out", "describe"]


def grid(space: Mapping[str, Sequence], first: Mapping | None = None) -> list[dict]:
    """Every combination of the values in ``space`` (a dict name -> values), as dicts.

    Parameters
    ----------
    space : mapping of str to sequence
        Parameter name -> the values to try (each at least one).
    first : mapping, optional
        A combination to put first (today's defaults: it then wins ties). It must be in the grid.

    Returns
    -------
    list of dict, ``prod(len(values))`` entries.
    """
    names = list(space)
    for n in names:
        if len(space[n]) < 1:
            raise ValueError(f"grid: parameter {n!r} has no values; give it at least one")
    out = [dict(zip(names, vals, strict=True)) for vals in itertools.product(*(space[n] for n in names))]
    if first is not None:
        want = {n: first[n] for n in names}
        if want not in out:
            raise ValueError(f"grid: the first combination {want} is not in the grid; add its values")
        out.remove(want)
        out.insert(0, want)
    return out


def score_matrix(
    candidates: Sequence,
    trials: Sequence,
    score: Callable[[object, object], object],
    *,
    n_outputs: int = 1,
    label: str = "",
    progress: bool = True,
) -> np.ndarray:
    """``scores[c, t] = score(candidates[c], trials[t])`` as a float array.

    Parameters
    ----------
    candidates, trials : sequences
    score : callable ``(candidate, trial) -> float`` (or ``n_outputs`` floats)
        The error of a candidate on a trial; lower is better.
    n_outputs : int
        1: ``score`` returns one float and the result is ``(C, T)``; more: it returns that many
        (e.g. total, heading, inclination) and the result is ``(C, T, n_outputs)``; select on
        ``[..., 0]``.

    An exception (``ValueError``/``FloatingPointError``/``np.linalg.LinAlgError``) in ``score``
    gives ``inf`` (the candidate is then never chosen on a training set with that trial).
    """
    if n_outputs < 1:
        raise ValueError(f"n_outputs must be at least 1, got {n_outputs}")
    out = np.empty((len(candidates), len(trials), n_outputs))
    t0 = time.perf_counter()
    for c, cand in enumerate(candidates):
        for t, tr in enumerate(trials):
            try:
                out[c, t] = np.asarray(score(cand, tr), dtype=float).reshape(n_outputs)
            except (ValueError, FloatingPointError, np.linalg.LinAlgError):
                out[c, t] = np.inf
        if progress:
            print(
                f"  {label} candidate {c + 1}/{len(candidates)} mean {np.mean(out[c, :, 0]):.4f}"
                f"  ({time.perf_counter() - t0:.0f} s)",
                file=sys.stderr,
            )
    return out[..., 0] if n_outputs == 1 else out


def best_on(scores: np.ndarray, train: Sequence[int]) -> int:
    """Index of the candidate with the lowest mean score over the ``train`` columns.

    Non-finite scores count as ``inf``; ties go to the lowest index.
    """
    s = np.asarray(scores, dtype=float)
    train = np.asarray(train, dtype=int)
    if s.ndim != 2 or s.shape[0] < 1:
        raise ValueError(f"scores must be (candidates, trials) with at least one candidate, got {s.shape}")
    if train.size < 1:
        raise ValueError("best_on needs at least one training trial")
    sub = s[:, train]
    sub = np.where(np.isfinite(sub), sub, np.inf)
    return int(np.argmin(sub.mean(axis=1)))


@dataclass(frozen=True)
class LotoResult:
    """Leave-one-trial-out selection on a score matrix ``(C, T)``.

    Attributes
    ----------
    chosen : (T,) int
        For each trial, the candidate chosen on the other trials.
    held_out : (T,) float
        That candidate's score on the trial (never seen when choosing).
    in_sample_best : int
        The candidate with the lowest mean over all trials (chosen by looking at every trial).
    """

    chosen: np.ndarray
    held_out: np.ndarray
    in_sample_best: int


def leave_one_trial_out(scores: np.ndarray) -> LotoResult:
    """For each trial: choose on the other trials (:func:`best_on`), score on it. Needs >= 2 trials."""
    s = np.asarray(scores, dtype=float)
    if s.ndim != 2 or s.shape[1] < 2:
        raise ValueError(
            f"leave-one-trial-out needs a (candidates, trials) matrix with >= 2 trials, got {s.shape}"
        )
    T = s.shape[1]
    chosen = np.array([best_on(s, [j for j in range(T) if j != k]) for k in range(T)], dtype=int)
    held = s[chosen, np.arange(T)]
    return LotoResult(chosen=chosen, held_out=held, in_sample_best=best_on(s, range(T)))


def describe(candidate: Mapping, defaults: Mapping) -> str:
    """The parameters of ``candidate`` that differ from ``defaults``, as ``name=value`` (or ``defaults``)."""
    diff = [f"{k}={v:g}" for k, v in candidate.items() if defaults.get(k) != v]
    return ", ".join(diff) if diff else "defaults"
