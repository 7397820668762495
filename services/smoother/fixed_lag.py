"""Fixed-lag smoothing on iSAM2 with the elimination kept in time order.

GTSAM's ``IncrementalFixedLagSmoother`` orders what each update
re-eliminates in two groups: the keys leaving the lag first, every other key
after them in whatever order COLAMD finds cheapest.  With the receiver's
slow error as a chain of states beside the keyframes, COLAMD eliminates
parts of that cheap chain ahead of the poses; the oldest keys then have
children in the Bayes tree, and marginalising them re-eliminates the whole
window, which COLAMD orders the same way again (measured on the heli: all
308 variables at most updates, 10-18 ms median).

Here the Bayes tree is kept a chain in time, oldest keys at the leaves:

* the part of the tree an update re-eliminates is predicted: every key from
  one time step before the oldest key that the new factors touch or that
  iSAM2 will relinearise (its delta over the threshold: iSAM2's own test).
  The keys from there on are passed as ``extraReelimKeys``, so they are
  re-eliminated whole;
* each time among them gets its own constraint group, oldest first,
  numbered from 1 (CCOLAMD reads a group number at or above the number of
  variables it orders out of bounds, so the numbering must not count the
  times that are not re-eliminated);
* a key iSAM2 re-eliminates beyond that prediction (a clique reaching
  further back) would be ordered freely: when the update's counts show one,
  the whole window is re-eliminated in time order at once (``reorders``);
* the keys older than the lag are then leaves, and ``marginalizeLeaves``
  removes them.  (It checks that they are leaves only in debug builds of
  GTSAM; a release build corrupts its tree instead.)

An update then re-eliminates its last few keyframes (about 20 variables).
"""

from __future__ import annotations

import bisect

import gtsam
import numpy as np

BATCH_SHARE = 0.6
"""iSAM2 re-eliminates the whole tree (a batch step, ordered by the constraint
groups alone, with every key not in them in group 0) when the old keys to
re-eliminate are 65 % of all; from a little below that, all keys are grouped."""


def set_relinearisation(params: gtsam.ISAM2Params, thresholds: dict[str, np.ndarray]):
    """Set on ``params`` what a fixed-lag smoother of this graph needs: the
    relinearisation threshold per kind of key ({symbol character: (tangent
    dim,) array}), checked at every update (the prediction in
    ``TimeOrderedFixedLag.update`` makes iSAM2's test), and removed factors'
    slots reused (marginalising removes factors every update, or the factor
    index grows with the run)."""
    threshold_map = gtsam.ISAM2ThresholdMap()
    for kind, threshold in thresholds.items():
        threshold_map.insert((kind, np.asarray(threshold, float)))
    params.setRelinearizeThreshold(threshold_map)
    params.relinearizeSkip = 1
    params.findUnusedFactorSlots = True


class TimeOrderedFixedLag:
    """Keeps the keys whose time is within ``lag_s`` of the newest.

    The interface is the part of ``IncrementalFixedLagSmoother`` the smoother
    uses: ``update(graph, values, stamps)`` with ``stamps`` {key: t s} for the
    new keys (not older than any key already in), estimates and marginals.

    params: iSAM2's (factorisation and the like); ``set_relinearisation``
        sets the rest on it.
    thresholds: {symbol character: (tangent dim,) array}, the relinearisation
        thresholds for every kind of key.
    """

    def __init__(self, lag_s: float, params: gtsam.ISAM2Params,
                 thresholds: dict[str, np.ndarray]):
        self.lag_s = lag_s
        self.reorders = 0  # whole-window time-ordered re-eliminations
        set_relinearisation(params, thresholds)
        self._isam = gtsam.ISAM2(params)
        self._thresholds = {ord(c): np.asarray(v, float) for c, v in thresholds.items()}
        self._keys: list[int] = []      # in time order
        self._t_s: list[float] = []     # their times
        self._thr = np.zeros(0)         # their thresholds, concatenated
        self._thr_key = np.zeros(0, int)  # index in _keys of each entry of _thr
        self.result: gtsam.ISAM2Result | None = None

    def update(self, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values,
               stamps: dict[int, float]) -> None:
        n_old = len(self._keys)
        first = n_old  # index of the oldest key of the predicted re-elimination
        if n_old:
            if min(stamps.values()) < self._t_s[-1]:
                raise ValueError("new keys must not be older than those in the smoother")
            index = {key: i for i, key in enumerate(self._keys)}
            touched = [index[key] for key in graph.keyVector() if key in index]
            if touched:
                first = min(touched)
            delta = np.abs(self._isam.getDelta().vector(self._keys))
            over = np.flatnonzero(delta > self._thr)
            if over.size:
                first = min(first, int(self._thr_key[over[0]]))
            # one time step further back: a clique can hold keys of two times
            if first > 0:
                first = bisect.bisect_left(self._t_s, self._t_s[first - 1])
        for key, t in sorted(stamps.items(), key=lambda item: item[1]):
            self._append(key, t)
        if n_old - first >= BATCH_SHARE * len(self._keys):
            first = 0  # iSAM2 will re-eliminate the whole tree: order all of it
        self.result = self._update_in_time_order(graph, values, first, n_old)
        # The counts iSAM2 reports: after a batch step, every key; after an
        # incremental one, the old keys it re-eliminated plus the keys the
        # update observed (the new factors' and the extra ones).
        reeliminated = self.result.getVariablesReeliminated()
        if reeliminated == len(self._keys):
            beyond = first > 0
        else:
            beyond = reeliminated - len(self.result.getObservedKeys()) > n_old - first
        if beyond:
            self.reorders += 1
            self._update_in_time_order(gtsam.NonlinearFactorGraph(), gtsam.Values(), 0,
                                       len(self._keys))
        leaving = bisect.bisect_left(self._t_s, self._t_s[-1] - self.lag_s)
        if leaving:
            keys = gtsam.KeyList()
            for key in self._keys[:leaving]:
                keys.push_back(key)
            self._isam.marginalizeLeaves(keys)
            self._drop(leaving)

    def _update_in_time_order(self, graph, values, first: int, n_old: int) -> gtsam.ISAM2Result:
        """iSAM2 update re-eliminating keys ``first`` on, one group per time."""
        groups = gtsam.KeyGroupMap()
        extra = gtsam.KeyList()
        group, t_prev = 0, None
        for i in range(first, len(self._keys)):
            if self._t_s[i] != t_prev:
                group, t_prev = group + 1, self._t_s[i]
            groups.insert2(self._keys[i], group)
            if i < n_old:
                extra.push_back(self._keys[i])
        params = gtsam.ISAM2UpdateParams()
        params.constrainedKeys = groups
        params.extraReelimKeys = extra
        return self._isam.update(graph, values, params)

    def _append(self, key: int, t: float):
        thr = self._thresholds[gtsam.Symbol(key).chr()]
        self._thr = np.concatenate([self._thr, thr])
        self._thr_key = np.concatenate([self._thr_key, np.full(thr.size, len(self._keys))])
        self._keys.append(key)
        self._t_s.append(t)

    def _drop(self, n: int):
        cut = np.searchsorted(self._thr_key, n)
        self._thr = self._thr[cut:]
        self._thr_key = self._thr_key[cut:] - n
        del self._keys[:n]
        del self._t_s[:n]

    def getISAM2(self) -> gtsam.ISAM2:  # noqa: N802 (GTSAM's names)
        return self._isam

    def marginalCovariance(self, key: int):  # noqa: N802
        return self._isam.marginalCovariance(key)

    def calculateEstimatePose3(self, key: int) -> gtsam.Pose3:  # noqa: N802
        return self._isam.calculateEstimatePose3(key)

    def calculateEstimateVector(self, key: int):  # noqa: N802
        return self._isam.calculateEstimateVector(key)

    def calculateEstimateConstantBias(self, key: int) -> gtsam.imuBias.ConstantBias:  # noqa: N802
        return self._isam.calculateEstimateConstantBias(key)
