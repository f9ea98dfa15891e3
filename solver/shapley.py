"""Shapley values of the planner's coalition game and the weights phi they yield (Eqs. 6–12).

A game is given as a vectorised characteristic function: a ``ValueFn`` maps a
boolean array of coalitions ``(M, n)`` (row ``m``, column ``i`` true when player
``i`` is in coalition ``m``) to their values ``(M,)``. Coalition ``k`` of a
table game is the bit mask ``k`` (bit ``i`` set when player ``i`` is a member).

The planner's game is a sum of pairwise terms, so :func:`pairwise_shapley` gives
its Shapley value in closed form; :func:`exact_shapley` (full enumeration, the
oracle), :func:`sample_shapley` (permutation sampling with a standard error) and
:func:`supernode_shapley` (the batch coarsening) work for any game.

Equation numbers are the project's (DESIGN.md §2): 6 the definition, 7
linearity, 8 a vehicle's value as its self game plus its pair games, 9
symmetry, 10 the null player, 12 the supernode rule, 13 the weighted potential.
Numbering the seed text's display equations in order gives 11 for the supernode
rule (label ``eq:supernode_shapley``) and 14 for the potential (label
``eq: finally potential function``); the labels are unambiguous.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

__all__ = [
    "MAX_EXACT_PLAYERS",
    "ValueFn",
    "all_coalitions",
    "batches_by_key",
    "exact_shapley",
    "pairwise_shapley",
    "pairwise_value_fn",
    "sample_shapley",
    "supernode_shapley",
    "table_value_fn",
    "weights_from_shapley",
]

ValueFn = Callable[[np.ndarray], np.ndarray]
"""Characteristic function: coalitions as a bool array ``(M, n)`` -> values ``(M,)``."""

MAX_EXACT_PLAYERS = 12
"""Largest player count :func:`exact_shapley` enumerates (2^12 = 4096 coalitions)."""

_DEFAULT_MAX_MASKS = 1 << 16


# --------------------------------------------------------------------------- helpers


def _check_n(n: int) -> int:
    if isinstance(n, bool) or not isinstance(n, int | np.integer):
        raise ValueError(f"n must be an integer, got {n!r}")
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    return int(n)


def _evaluate(value_fn: ValueFn, masks: np.ndarray) -> np.ndarray:
    """Call ``value_fn`` once and check it returned ``(M,)`` finite values."""
    values = np.asarray(value_fn(masks), dtype=float)
    if values.shape != (masks.shape[0],):
        raise ValueError(
            f"value_fn must return shape ({masks.shape[0]},) for {masks.shape[0]} coalitions, "
            f"got {values.shape}"
        )
    if not np.all(np.isfinite(values)):
        raise ValueError("value_fn returned non-finite values")
    return values


def _bits(n: int) -> np.ndarray:
    """``(2^n, n)`` bool: row ``k`` is coalition bit mask ``k``."""
    ks = np.arange(1 << n, dtype=np.int64)
    return ((ks[:, None] >> np.arange(n, dtype=np.int64)) & 1).astype(bool)


def all_coalitions(n: int) -> np.ndarray:
    """All ``2^n`` coalitions as a bool array ``(2^n, n)``; row ``k`` is bit mask ``k``."""
    n = _check_n(n)
    if n > MAX_EXACT_PLAYERS:
        raise ValueError(f"refusing to enumerate 2^{n} coalitions (n <= {MAX_EXACT_PLAYERS})")
    return _bits(n)


def table_value_fn(table: np.ndarray) -> ValueFn:
    """Game given by its values on all ``2^n`` coalitions, indexed by bit mask."""
    table = np.asarray(table, dtype=float)
    if table.ndim != 1 or table.size < 2 or table.size & (table.size - 1):
        raise ValueError(f"table must be 1-D with 2^n entries (n >= 1), got shape {table.shape}")
    if not np.all(np.isfinite(table)):
        raise ValueError("table must be finite")
    n = table.size.bit_length() - 1
    powers = np.left_shift(1, np.arange(n, dtype=np.int64))
    frozen = table.copy()
    frozen.setflags(write=False)

    def value(masks: np.ndarray) -> np.ndarray:
        masks = np.asarray(masks, dtype=bool)
        if masks.ndim != 2 or masks.shape[1] != n:
            raise ValueError(f"masks must have shape (M, {n}), got {masks.shape}")
        return frozen[masks.astype(np.int64) @ powers]

    return value


def _check_pairwise(w: np.ndarray, singleton: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    w = np.asarray(w, dtype=float)
    if w.ndim != 2 or w.shape[0] != w.shape[1] or w.shape[0] < 1:
        raise ValueError(f"w must be a square (n, n) array with n >= 1, got shape {w.shape}")
    if not np.all(np.isfinite(w)):
        raise ValueError("w must be finite")
    tol = 1e-9 * max(1.0, float(np.max(np.abs(w))))
    if np.max(np.abs(w - w.T)) > tol:
        raise ValueError("w must be symmetric (w_ij is the pair term of {i, j})")
    if np.max(np.abs(np.diag(w))) > tol:
        raise ValueError("w must have a zero diagonal (a vehicle is not paired with itself)")
    n = w.shape[0]
    w = 0.5 * (w + w.T)
    np.fill_diagonal(w, 0.0)
    if singleton is None:
        s = np.zeros(n)
    else:
        s = np.asarray(singleton, dtype=float)
        if s.shape != (n,):
            raise ValueError(f"singleton must have shape ({n},), got {s.shape}")
        if not np.all(np.isfinite(s)):
            raise ValueError("singleton must be finite")
        s = s.copy()
    return w, s


# --------------------------------------------------------------------------- pairwise game


def pairwise_value_fn(w: np.ndarray, singleton: np.ndarray | None = None) -> ValueFn:
    """The pairwise game ``v(K) = sum_{i in K} s_i + sum_{i<j in K} w_ij``.

    This is the shape of the planner's characteristic function: the group part
    of the potential (Eq. 13) restricted to a coalition's members, plus optional
    self terms. ``w`` is symmetric ``(n, n)`` with a zero diagonal.
    """
    w, s = _check_pairwise(w, singleton)
    n = s.size
    w.setflags(write=False)
    s.setflags(write=False)

    def value(masks: np.ndarray) -> np.ndarray:
        masks = np.asarray(masks, dtype=bool)
        if masks.ndim != 2 or masks.shape[1] != n:
            raise ValueError(f"masks must have shape (M, {n}), got {masks.shape}")
        x = masks.astype(float)
        return x @ s + 0.5 * np.einsum("mi,mi->m", x @ w, x)

    return value


def pairwise_shapley(w: np.ndarray, singleton: np.ndarray | None = None) -> np.ndarray:
    """Closed-form Shapley value of the pairwise game: ``phi_i = s_i + 0.5 * sum_j w_ij``.

    By linearity (Eq. 7) the value of a sum of games is the sum of their values
    (Eq. 8); a one-pair game ``{i, j} -> w_ij`` has two symmetric players (Eq. 9)
    and every other player null (Eq. 10), so each pair term is split equally.
    """
    w, s = _check_pairwise(w, singleton)
    return s + 0.5 * w.sum(axis=1)


# --------------------------------------------------------------------------- general games


def exact_shapley(value_fn: ValueFn, n: int) -> np.ndarray:
    """Shapley value by full enumeration of the ``2^n`` coalitions (Eq. 6).

    ``phi_i = sum_{K not containing i} |K|! (n-|K|-1)! / n! * (v(K + i) - v(K))``.
    ``value_fn`` is called once, on all coalitions; ``n <= 12`` (the test oracle).
    """
    n = _check_n(n)
    if n > MAX_EXACT_PLAYERS:
        raise ValueError(
            f"exact enumeration is limited to n <= {MAX_EXACT_PLAYERS} players, got {n}; "
            "use sample_shapley or supernode_shapley"
        )
    bits = _bits(n)
    values = _evaluate(value_fn, bits)
    sizes = bits.sum(axis=1)
    # Eq. 6 weight of a coalition of size s not containing i: s! (n-s-1)! / n!
    weight = np.array([1.0 / (n * math.comb(n - 1, s)) for s in range(n)])
    # row i: the 2^(n-1) coalitions without i (np.nonzero walks rows in order)
    without = np.nonzero(~bits.T)[1].reshape(n, 1 << (n - 1))
    with_i = without | (1 << np.arange(n, dtype=np.int64))[:, None]
    marginal = values[with_i] - values[without]
    return np.asarray((marginal * weight[sizes[without]]).sum(axis=1), dtype=float)


def sample_shapley(
    value_fn: ValueFn,
    n: int,
    n_perm: int,
    rng: np.random.Generator,
    *,
    max_masks: int = _DEFAULT_MAX_MASKS,
) -> tuple[np.ndarray, np.ndarray]:
    """Shapley value by permutation sampling (Eq. 6 as an expectation over orders).

    Draws ``ceil(n_perm / 2)`` random orders and their reverses (antithetic
    pairs); a player's marginal contribution averaged over a pair is one i.i.d.
    sample, so the standard error is the pairs' standard deviation over
    sqrt(pairs). For a pairwise game one pair is already exact. All prefix
    coalitions of a batch of orders go to ``value_fn`` in one call, batches
    holding at most ``max_masks`` coalitions. Returns ``(estimate, std_error)``.
    """
    n = _check_n(n)
    if isinstance(n_perm, bool) or not isinstance(n_perm, int | np.integer) or n_perm < 4:
        raise ValueError(f"n_perm must be an integer >= 4 (two antithetic pairs), got {n_perm!r}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator")
    n_pairs = (int(n_perm) + 1) // 2
    per_pair = 2 * (n + 1)
    pairs_per_batch = max(1, int(max_masks) // per_pair)
    positions = np.arange(n + 1)[None, :, None]
    samples = np.empty((n_pairs, n))
    done = 0
    while done < n_pairs:
        b = min(pairs_per_batch, n_pairs - done)
        order = rng.permuted(np.tile(np.arange(n), (b, 1)), axis=1)
        rank = np.argsort(order, axis=1)  # rank[p, i]: position of player i in order p
        ranks = np.concatenate([rank, n - 1 - rank])  # the reversed orders
        # prefix k of order p holds the players ranked before k: (2b, n + 1, n)
        masks = ranks[:, None, :] < positions
        values = _evaluate(value_fn, masks.reshape(-1, n)).reshape(2 * b, n + 1)
        step = np.diff(values, axis=1)  # marginal contribution of the player at each position
        contrib = np.take_along_axis(step, ranks, axis=1)
        samples[done : done + b] = 0.5 * (contrib[:b] + contrib[b:])
        done += b
    estimate = samples.mean(axis=0)
    std_error = samples.std(axis=0, ddof=1) / math.sqrt(n_pairs)
    return estimate, std_error


def supernode_shapley(value_fn: ValueFn, n: int, batches: Sequence[Sequence[int]]) -> np.ndarray:
    """Supernode (batch) coarsening of the Shapley value (Eq. 12).

    Each batch ``b`` becomes one player of a coarse game whose coalitions are
    unions of batches; its exact value ``phi_b`` (Eq. 6 over the supernodes, so
    at most 12 batches) is redistributed to members in proportion to their
    singleton worth ``S({i}) = v({i}) - v(empty)`` when ``sum_{j in b} S({j}) > 0``,
    else equally. Batch totals, hence efficiency, are preserved; size-1 batches
    give the exact value. The batches must partition ``range(n)``.

    As in the paper, a proportional share can be negative for a member whose
    singleton worth is negative while its batch's sum is positive. In the risk
    game (all terms <= 0) the sums are never positive: the split is equal.
    """
    n = _check_n(n)
    members = _check_partition(batches, n)
    nb = len(members)
    if nb > MAX_EXACT_PLAYERS:
        raise ValueError(
            f"supernode_shapley enumerates the batches: at most {MAX_EXACT_PLAYERS} batches, "
            f"got {nb}; use larger batches"
        )
    membership = np.zeros((nb, n), dtype=bool)
    batch_of = np.empty(n, dtype=np.int64)
    for b, idx in enumerate(members):
        membership[b, idx] = True
        batch_of[idx] = b

    def coarse(super_masks: np.ndarray) -> np.ndarray:
        return _evaluate(value_fn, super_masks[:, batch_of])

    phi_b = exact_shapley(coarse, nb)
    probe = np.concatenate([np.zeros((1, n), dtype=bool), np.eye(n, dtype=bool)])
    probe_values = _evaluate(value_fn, probe)
    single = probe_values[1:] - probe_values[0]  # S({i}) measured from the empty coalition
    batch_single = membership.astype(float) @ single
    size = membership.sum(axis=1)
    proportional = batch_single > 0.0
    share = np.where(
        proportional[batch_of],
        single / np.where(proportional, batch_single, 1.0)[batch_of],
        1.0 / size[batch_of],
    )
    return np.asarray(phi_b[batch_of] * share, dtype=float)


def _check_partition(batches: Sequence[Sequence[int]], n: int) -> list[np.ndarray]:
    members: list[np.ndarray] = []
    seen = np.zeros(n, dtype=np.int64)
    for b, batch in enumerate(batches):
        idx = np.asarray(list(batch))
        if idx.size == 0:
            raise ValueError(f"batch {b} is empty")
        if idx.ndim != 1 or not np.issubdtype(idx.dtype, np.integer):
            raise ValueError(f"batch {b} must be a sequence of player indices, got {batch!r}")
        if idx.min() < 0 or idx.max() >= n:
            raise ValueError(f"batch {b} has a player index outside range({n}): {batch!r}")
        np.add.at(seen, idx, 1)
        members.append(idx.astype(np.int64))
    if not members:
        raise ValueError("batches must not be empty")
    if np.any(seen != 1):
        twice = np.flatnonzero(seen > 1).tolist()
        missing = np.flatnonzero(seen == 0).tolist()
        raise ValueError(f"batches must partition range({n}): repeated {twice}, missing {missing}")
    return members


def batches_by_key(keys: np.ndarray, max_size: int) -> list[list[int]]:
    """Group players with equal key (e.g. inbound lane) into batches of at most ``max_size``.

    Within a key, players keep the order given (the caller orders them by
    position, so a batch is a run of neighbours) and are cut into consecutive
    chunks; keys appear in order of first occurrence. These are the supernodes
    of Eq. 12.
    """
    keys = np.asarray(keys)
    if keys.ndim != 1 or keys.size < 1:
        raise ValueError(f"keys must be a non-empty 1-D array, got shape {keys.shape}")
    if isinstance(max_size, bool) or not isinstance(max_size, int | np.integer) or max_size < 1:
        raise ValueError(f"max_size must be an integer >= 1, got {max_size!r}")
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    batches: list[list[int]] = []
    for u in np.argsort(first, kind="stable"):
        group = np.flatnonzero(inverse == u).tolist()
        batches.extend(group[k : k + int(max_size)] for k in range(0, len(group), int(max_size)))
    return batches


# --------------------------------------------------------------------------- weights


def weights_from_shapley(shap: np.ndarray, floor: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Map Shapley values of the risk game to potential weights; returns ``(w, phi)``.

    The planner's characteristic game scores risk: every pair term is
    ``r_g - C <= 0`` (the group reward minus its cap), so a vehicle's Shapley
    value is ``<= 0`` and its magnitude is its impact on the system. Hence

    - impact ``m_i = max(-shap_i, 0)`` (a positive value, i.e. no risk added,
      counts as no impact);
    - raw weight ``w_i = n * m_i / sum(m)``: mean 1, order-preserving, and a null
      player (Eq. 10) gets exactly 0; all ones when ``sum(m)`` is ~0 (nobody
      matters more than anybody else);
    - the weight used in the potential (Eq. 13) is
      ``phi_i = floor + (1 - floor) * w_i``: mean 1 as well, but never below
      ``floor``, so no vehicle drops out of the optimisation and it stays
      well-posed.
    """
    shap = np.asarray(shap, dtype=float)
    if shap.ndim != 1 or shap.size < 1:
        raise ValueError(f"shap must be a non-empty 1-D array, got shape {shap.shape}")
    if not np.all(np.isfinite(shap)):
        raise ValueError("shap must be finite")
    floor = float(floor)
    if not 0.0 <= floor <= 1.0:
        raise ValueError(f"floor must lie in [0, 1], got {floor}")
    n = shap.size
    impact = np.maximum(-shap, 0.0)
    total = float(impact.sum())
    if total <= 1e-12 * max(1.0, float(np.abs(shap).sum())):
        w = np.ones(n)
    else:
        w = n * impact / total
    phi = floor + (1.0 - floor) * w
    return w, phi
