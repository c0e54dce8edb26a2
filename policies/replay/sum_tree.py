"""A vectorised sum tree: batch updates and batch prefix-sum searches in O(B log n).

The tree is a complete binary tree over ``capacity = 2**depth ≥ n`` leaves, kept in one
float64 array in heap order: node 1 is the root, node ``k`` has children ``2k`` and
``2k + 1``, leaf ``i`` is node ``capacity + i``; the ``capacity - n`` padding leaves hold 0.
Every internal node holds the sum of its two children,

.. math:: T_k = T_{2k} + T_{2k+1}, \\qquad T_1 = \\sum_i v_i,

always recomputed from the children (never by adding a difference), so the whole tree is a
pure function of its leaves: no drift accumulates over millions of updates, and rebuilding
it from saved leaves (:meth:`SumTree.from_values`) gives bit-identical sums.

Both batch operations loop over the ``depth = ⌈log2 n⌉`` tree levels only; each level is one
numpy operation over the batch, never a Python loop over leaves or batch items.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from simulator.errors import InputError

__all__ = ["SumTree"]


class SumTree:
    """Sums of non-negative leaf values over a complete binary tree (numpy, float64).

    Parameters
    ----------
    n
        Number of leaves (≥ 1). All start at 0.

    Notes
    -----
    Memory: ``2 · capacity`` float64, under ``32 n`` bytes (525,600 leaves: capacity 2²⁰,
    16.8 MB). :meth:`set` costs O(B log n) for a batch of B leaves, :meth:`find` O(B log n),
    :meth:`total` O(1).
    """

    def __init__(self, n: int) -> None:
        n = int(n)
        if n < 1:
            raise InputError(f"a sum tree needs at least one leaf, not {n}")
        self._n = n
        self._depth = max(0, (n - 1).bit_length())
        self._capacity = 1 << self._depth
        self._tree: NDArray[np.float64] = np.zeros(2 * self._capacity, dtype=np.float64)
        self._levels: NDArray[np.int64] = np.arange(1, self._depth + 1, dtype=np.int64)

    @classmethod
    def from_values(cls, values: ArrayLike) -> SumTree:
        """A tree whose leaves are ``values`` (1-D, finite, ≥ 0), built bottom-up in O(n)."""
        leaves = np.asarray(values, dtype=np.float64)
        if leaves.ndim != 1:
            raise InputError(f"sum tree leaves must be 1-D, not of shape {leaves.shape}")
        tree = cls(len(leaves))
        _check_values(leaves)
        tree._tree[tree._capacity : tree._capacity + tree._n] = leaves
        tree._rebuild()
        return tree

    def __len__(self) -> int:
        return self._n

    @property
    def depth(self) -> int:
        """Number of levels below the root, :math:`⌈\\log_2 n⌉`."""
        return self._depth

    @property
    def values(self) -> NDArray[np.float64]:
        """A copy of the ``(n,)`` leaf values."""
        return self._tree[self._capacity : self._capacity + self._n].copy()

    def get(self, indices: ArrayLike) -> NDArray[np.float64]:
        """Leaf values at ``indices`` (any shape of integers in ``[0, n)``)."""
        leaves = self._check_indices(indices)
        result: NDArray[np.float64] = self._tree[self._capacity + leaves]
        return result

    def total(self) -> float:
        """Sum of all leaves, :math:`T_1 = \\sum_i v_i` (the root)."""
        return float(self._tree[1])  # with one leaf (capacity 1) node 1 is that leaf

    def set(self, indices: ArrayLike, values: ArrayLike) -> None:
        """Set leaves ``indices`` to ``values`` and refresh their ancestors, in O(B log n).

        Parameters
        ----------
        indices
            ``(B,)`` leaf indices in ``[0, n)``; duplicates allowed: the **last** value given
            for a leaf wins (as a sequential loop of single updates would leave it).
        values
            ``(B,)`` (or a scalar, broadcast) finite values ≥ 0.
        """
        leaves = self._check_indices(indices).ravel()
        new = np.broadcast_to(np.asarray(values, dtype=np.float64), leaves.shape)
        _check_values(new)
        if leaves.size == 0:
            return
        # The last occurrence of each leaf: unique over the reversed batch.
        unique, first_in_reversed = np.unique(leaves[::-1], return_index=True)
        nodes = unique + self._capacity
        self._tree[nodes] = new[::-1][first_in_reversed]
        # Ancestors of every leaf, (depth, B), one row per level from the bottom up. A node
        # shared by several leaves is written several times with the same sum: harmless.
        ancestors = nodes[None, :] >> self._levels[:, None]
        left = ancestors << 1
        tree = self._tree
        for node, child in zip(ancestors, left, strict=True):
            tree[node] = tree[child] + tree[child + 1]

    def find(self, prefix_sums: ArrayLike) -> NDArray[np.int64]:
        """Leaves whose cumulative interval contains each prefix sum, in O(B log n).

        For a prefix sum :math:`u ∈ [0, T_1)` the result is the leaf :math:`i` with
        :math:`\\sum_{j<i} v_j ≤ u < \\sum_{j≤i} v_j` (``np.searchsorted(np.cumsum(v), u,
        side="right")``). Values outside ``[0, T_1]`` are clipped into it; a leaf of value 0
        is never returned, even when rounding pushes ``u`` to or past a subtree's sum (the
        search then keeps to the side with a positive sum).

        Parameters
        ----------
        prefix_sums
            Any shape of floats; the result has the same shape.

        Raises
        ------
        InputError
            If all leaves are 0 (nothing to find).
        """
        total = self.total()
        if not total > 0:
            raise InputError("sum tree total is 0: no leaf can be found")
        u = np.clip(np.asarray(prefix_sums, dtype=np.float64), 0.0, total)
        shape = u.shape
        u = u.ravel().copy()
        nodes = np.ones(u.shape, dtype=np.int64)
        tree = self._tree
        for _ in range(self._depth):
            nodes <<= 1  # the left child
            left_sum = tree[nodes]
            right = u >= left_sum
            right &= tree[nodes + 1] > 0
            np.subtract(u, left_sum, out=u, where=right)
            nodes += right
        result: NDArray[np.int64] = (nodes - self._capacity).reshape(shape)
        return result

    def _rebuild(self) -> None:
        """Recompute every internal node from the leaves, one level at a time."""
        for level in range(self._depth - 1, -1, -1):
            lo, hi = 1 << level, 2 << level
            self._tree[lo:hi] = (
                self._tree[2 * lo : 2 * hi : 2] + self._tree[2 * lo + 1 : 2 * hi : 2]
            )

    def _check_indices(self, indices: ArrayLike) -> NDArray[np.int64]:
        array = np.asarray(indices)
        if array.size and not np.issubdtype(array.dtype, np.integer):
            raise InputError(f"sum tree indices must be integers, not {array.dtype}")
        leaves = array.astype(np.int64, copy=False)
        if leaves.size and (leaves.min() < 0 or leaves.max() >= self._n):
            raise InputError(
                f"sum tree indices must be in [0, {self._n}): got {leaves.min()}…{leaves.max()}"
            )
        return leaves


def _check_values(values: NDArray[np.float64]) -> None:
    if values.size and not (np.isfinite(values).all() and values.min() >= 0):
        raise InputError("sum tree values must be finite and non-negative")
