"""Fit-and-split box decomposition (Huebner, Ruthotto & Kragic, ICRA 2008).

Start with the minimum-volume bounding box of all points. To try a box: voxelise its points in
its own frame (cubic cells of equal size), project the voxels onto the box's three face planes
(the paper's binary projection grids) and propose cuts — planes perpendicular to one box axis:
per axis, the paper's "best cut" (the one that minimises the summed area of the two parts'
bounding rectangles on a face grid), the cut at the sharpest change of a grid's occupancy, and
the cut whose two parts have the smallest voxel bounding volume. The proposal with the smallest
parts' volume is tried: split the points by it, fit a minimum-volume box to each half, and
accept the split when the volume gain Θ is below the threshold ``gain`` (paper: 0.93; 0.9–0.95
work well; a higher threshold accepts more splits).

**Θ is over the whole decomposition** (``scope="decomposition"``, the default): the summed volume
of all boxes after the split over the summed volume before it,

    Θ = (V_total − V(box) + V(half 1) + V(half 2)) / V_total .

For the first split this is the box's own gain. Later, a small box must save much of its own
volume to be split: the decomposition stops refining boxes that hardly matter, and the curved
surface patches of a single-view cloud — whose boxes always shrink when cut, since a flatter
patch has a thinner box — are not shredded into slivers. ``scope="box"`` gives the local gain
``(V(half 1) + V(half 2)) / V(box)``, which compares the halves with their box alone.

A half with fewer than ``min_points`` points is noise: when the split is accepted it is dropped.
Both halves count in Θ, so only a split that pays off drops anything — a far outlier cluster,
not the end of a real part. Accepted halves are tried in turn, largest volume first, until no
box splits, ``max_boxes`` boxes exist or ``max_tries`` tries were made.

**Lookahead** (beyond the paper): a greedy single cut cannot see that a table (a top on four
legs) splits well, since cutting off the top alone saves no volume. When Θ misses the threshold,
every proposal gets a two-cut estimate Θ₂ (the cut, then the best cut of each half, as voxel
bounding volumes in this box's frame, in the same scope as Θ); when the best Θ₂ is below
``lookahead_gain`` (default 0.7) that split is accepted and its halves are tried like any
other box. The bar is well below ``gain`` because round shapes reach Θ₂ ≈ 0.8 with two cuts and
must not be sliced by it; a table reaches about 0.3. Nor may it peel off a layer thinner than
5 mm: on a single-view cloud that is one visible face of a solid, not a part.
``lookahead=False`` gives the paper's rule.

The choice of cut depends only on the box's points, never on the threshold, and a higher
threshold only accepts more, so a higher threshold does not give fewer boxes (tested).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass, field

import numpy as np

from boxgrasp.box import FACE_NAMES, Box
from boxgrasp.compiled import compiled
from boxgrasp.errors import InputError
from boxgrasp.mvbb import fit_columns, fit_hull, search_hull
from boxgrasp.points import MIN_POINTS, as_points, pick

#: The paper's volume-gain threshold.
GAIN = 0.93
#: Default noise threshold: a part with fewer points than this fraction of the input (and at
#: least :data:`MIN_POINTS_FLOOR`) is dropped as noise.
MIN_POINTS_FRACTION = 0.01
MIN_POINTS_FLOOR = 30
#: Default bar of the two-cut lookahead estimate Θ₂ (see the module docstring).
LOOKAHEAD_GAIN = 0.7
#: The thinnest half (m) a lookahead split may produce (see :meth:`_Splitter.thick`).
LOOKAHEAD_MIN_THICKNESS = 0.005
#: Two-cut estimates closer than this count as tied (see :meth:`_Splitter.try_split`).
LOOKAHEAD_TIE = 0.02
#: Where the volume gain Θ is measured (see the module docstring).
SCOPES = ("decomposition", "box")
#: Caps on the decomposition.
MAX_BOXES = 16
MAX_TRIES = 64
#: Cells along a box's longest side in the cut-search grids (fewer for sparse boxes, >= 8).
GRID_CELLS = 32


@dataclass(frozen=True, eq=False)
class Part:
    """One box of the decomposition: its tree ``node`` id (as in the steps), the box, and the
    indices ``(n,)`` of its points in the input array."""

    node: int
    box: Box
    indices: np.ndarray

    @property
    def count(self) -> int:
        return len(self.indices)


@dataclass(frozen=True, eq=False)
class Cut:
    """A cutting plane: perpendicular to box axis ``axis`` at ``offset`` (m, from the box centre
    along that axis), proposed by the projection grid of face ``face``. ``point`` and ``normal``
    ``(3,)`` give the plane in the input frame."""

    axis: int
    offset: float
    face: str
    point: np.ndarray
    normal: np.ndarray


@dataclass(frozen=True, eq=False)
class Step:
    """One try at splitting a box. ``code`` is one of ``split``, ``split_lookahead``,
    ``gain_too_small``, ``both_parts_noise``, ``no_cut``, ``max_boxes``, ``max_tries``;
    ``reason`` is a sentence with the numbers that decided it."""

    index: int
    node: int
    points: int
    volume: float
    cut: Cut | None
    area_ratio: float | None
    gain: float | None
    lookahead_gain: float | None
    accepted: bool
    code: str
    reason: str
    children: tuple[int, ...] = ()
    dropped: int = 0


@dataclass(frozen=True, eq=False)
class Decomposition:
    """The result of :func:`decompose`: the final boxes (largest first), every step tried, the
    indices of the points dropped as noise, and the parameters used."""

    boxes: tuple[Part, ...]
    steps: tuple[Step, ...]
    dropped: np.ndarray
    gain: float
    min_points: int
    lookahead_gain: float | None = LOOKAHEAD_GAIN
    scope: str = "decomposition"
    params: dict = field(default_factory=dict)
    #: The first box, around every point (before any split or noise drop).
    root: Part | None = None

    @property
    def tries(self) -> int:
        return sum(1 for step in self.steps if step.cut is not None)

    @property
    def accepted(self) -> int:
        return sum(1 for step in self.steps if step.accepted)

    @property
    def volume(self) -> float:
        return float(sum(part.box.volume for part in self.boxes))


def default_min_points(count: int) -> int:
    """The default noise threshold for a cloud of ``count`` points."""
    return max(MIN_POINTS_FLOOR, math.ceil(MIN_POINTS_FRACTION * count))


def decompose(
    points,
    gain: float = GAIN,
    *,
    min_points: int | None = None,
    max_boxes: int = MAX_BOXES,
    max_tries: int = MAX_TRIES,
    lookahead: bool = True,
    lookahead_gain: float = LOOKAHEAD_GAIN,
    scope: str = "decomposition",
    grid_cells: int = GRID_CELLS,
) -> Decomposition:
    """Approximate ``points (N, 3)`` by a set of minimum-volume boxes (fit-and-split).

    Args:
        points: the object's points, metres; at least 4, all finite.
        gain: the volume-gain threshold Θ below which a split is accepted, in (0, 1].
        min_points: parts with fewer points are dropped as noise (default:
            ``max(30, ceil(0.01 N))``).
        max_boxes, max_tries: caps on the number of boxes and of split tries.
        lookahead: also accept a split whose two-cut estimate Θ₂ is below ``lookahead_gain``.
        scope: ``"decomposition"`` (Θ over all boxes) or ``"box"`` (Θ local to the box tried).
        grid_cells: cells along a box's longest side in the projection grids.

    Raises :class:`~boxgrasp.errors.InputError` for bad points or parameters.
    """
    array = as_points(points, min_points=MIN_POINTS)
    if not 0 < gain <= 1:
        raise InputError(f"gain must be in (0, 1], got {gain}", field="gain", code="out_of_range")
    if min_points is None:
        min_points = default_min_points(len(array))
    if not 1 <= min_points <= len(array):
        raise InputError(
            f"min_points must be between 1 and the number of points ({len(array)}), "
            f"got {min_points}",
            field="min_points",
            code="out_of_range",
        )
    if max_boxes < 1:
        raise InputError(f"max_boxes must be >= 1, got {max_boxes}", field="max_boxes",
                         code="out_of_range")
    if max_tries < 0:
        raise InputError(f"max_tries must be >= 0, got {max_tries}", field="max_tries",
                         code="out_of_range")
    if not 0 < lookahead_gain <= 1:
        raise InputError(f"lookahead_gain must be in (0, 1], got {lookahead_gain}",
                         field="lookahead_gain", code="out_of_range")
    if scope not in SCOPES:
        raise InputError(f"scope must be one of {', '.join(SCOPES)}; got {scope!r}",
                         field="scope", code="unknown_value")
    if grid_cells < 4:
        raise InputError(f"grid_cells must be >= 4, got {grid_cells}", field="grid_cells",
                         code="out_of_range")
    return fit_and_split(array, gain, min_points=min_points, max_boxes=max_boxes,
                         max_tries=max_tries, lookahead_gain=lookahead_gain if lookahead else None,
                         scope=scope, grid_cells=grid_cells)


def fit_and_split(points: np.ndarray, gain: float = GAIN, *, min_points: int | None = None,
                  max_boxes: int = MAX_BOXES, max_tries: int = MAX_TRIES,
                  lookahead_gain: float | None = LOOKAHEAD_GAIN, scope: str = "decomposition",
                  grid_cells: int = GRID_CELLS) -> Decomposition:
    """:func:`decompose` of points already validated (finite ``(N, 3)``, at least
    :data:`~boxgrasp.points.MIN_POINTS`) with parameters already checked, as the planner has
    them from its door; ``lookahead_gain`` None: the paper's rule alone."""
    if min_points is None:
        min_points = default_min_points(len(points))
    return _Splitter(points, gain, min_points, max_boxes, max_tries, lookahead_gain, scope,
                     grid_cells).run()


class _Splitter:
    """The state of one decomposition: the points (as ``(3, N)`` columns), the queue of boxes
    waiting to be tried (largest first), the final boxes and the steps."""

    def __init__(self, array, gain, min_points, max_boxes, max_tries, lookahead_gain, scope,
                 grid_cells):
        self.columns = np.ascontiguousarray(array.T)
        self.gain = gain
        self.min_points = min_points
        self.max_boxes = max_boxes
        self.max_tries = max_tries
        self.lookahead_gain = lookahead_gain
        self.scope = scope
        self.grid_cells = grid_cells
        self.steps: list[Step] = []
        self.final: list[Part] = []
        self.queue: list[tuple[float, int, Part]] = []
        self.dropped: list[np.ndarray] = []
        self.next_node = 0
        #: Turn down splits that cannot pass before fitting them (see :meth:`evaluate`).
        self.bound = True

    def new_part(self, box: Box, indices: np.ndarray) -> Part:
        part = Part(self.next_node, box, indices)
        self.next_node += 1
        heapq.heappush(self.queue, (-box.volume, part.node, part))
        return part

    def run(self) -> Decomposition:
        every = np.arange(self.columns.shape[1])
        root = self.new_part(fit_columns(self.columns), every)
        tries = 0
        while self.queue:
            _, _, part = heapq.heappop(self.queue)
            boxes = len(self.final) + len(self.queue) + 1
            if boxes >= self.max_boxes or tries >= self.max_tries:
                code, what = (
                    ("max_boxes", f"{self.max_boxes} boxes reached")
                    if boxes >= self.max_boxes
                    else ("max_tries", f"{self.max_tries} tries reached")
                )
                self.record(part, None, code=code, reason=f"not tried: {what}")
                self.final.append(part)
                continue
            tries += 1
            self.try_split(part)
        self.final.sort(key=lambda p: (-p.box.volume, p.node))
        dropped = np.sort(np.concatenate(self.dropped)) if self.dropped else np.zeros(0, int)
        return Decomposition(
            boxes=tuple(self.final),
            steps=tuple(self.steps),
            dropped=dropped,
            gain=self.gain,
            min_points=self.min_points,
            lookahead_gain=self.lookahead_gain,
            scope=self.scope,
            params={
                "max_boxes": self.max_boxes,
                "max_tries": self.max_tries,
                "grid_cells": self.grid_cells,
            },
            root=root,
        )

    def record(self, part: Part, cut, *, code, reason, accepted=False, **values) -> None:
        self.steps.append(
            Step(
                index=len(self.steps),
                node=part.node,
                points=part.count,
                volume=part.box.volume,
                cut=cut,
                area_ratio=values.get("area_ratio"),
                gain=values.get("gain"),
                lookahead_gain=values.get("lookahead_gain"),
                accepted=accepted,
                code=code,
                reason=reason,
                children=values.get("children", ()),
                dropped=values.get("dropped", 0),
            )
        )

    def try_split(self, part: Part) -> None:
        box = part.box
        local = box.rotation.T @ np.take(self.columns, part.indices, axis=1)
        local -= (box.rotation.T @ box.center)[:, None]
        cells = min(max(math.isqrt(part.count) // 2, 8), self.grid_cells)
        grid = _VoxelGrid(local, box.half_extents, float(box.extents.max()) / cells)
        proposals = grid.proposals()
        if not proposals:
            self.record(part, None, code="no_cut", reason="no cut leaves points on both sides")
            self.final.append(part)
            return
        # The paper's rule first: the best single cut, by its two parts' voxel bounding volume.
        first = min(proposals, key=lambda p: (p.single, p.ratio))
        trial = self.evaluate(part, local, grid, first)
        if trial.noise_only:
            self.record(part, trial.cut, code="both_parts_noise", area_ratio=first.ratio,
                        reason=f"{trial.where}: both parts ({len(trial.halves[0])} and "
                        f"{len(trial.halves[1])} points) are below min_points {self.min_points}")
            self.final.append(part)
            return
        if trial.theta < self.gain:
            self.accept(part, trial, "split",
                        f"volume gain Θ = {trial.theta:.3f} < {self.gain:.3f}")
            return
        theta2 = None
        # Any cut's parts cover every occupied voxel, so the two-cut estimate is at least the
        # box's fill ratio: when even that cannot pass, the lookahead is skipped.
        if self.lookahead_gain is not None and (
            self.scoped(box.volume, box.volume * grid.fill) < self.lookahead_gain
        ):
            # Lookahead: the cut whose halves split best in turn (the two-cut estimate).
            for proposal, estimate in zip(proposals, grid.two_cut_estimates(proposals),
                                          strict=True):
                proposal.estimate = float(estimate)
            # Near-ties are common (a table: the top off, or two legs with a slice of the top)
            # and voxel noise would decide them; when the split will be taken, one more level
            # of cuts decides, then the cut that frees the most compact part (the top plate
            # fills its box, a slice with two legs does not), then the more balanced cut.
            best = min(p.estimate for p in proposals)
            tied = [p for p in proposals if p.estimate <= best + LOOKAHEAD_TIE]
            if len(tied) > 1 and self.scoped(box.volume, box.volume * best) < self.lookahead_gain:
                for proposal in tied:
                    proposal.deeper = grid.three_cut_estimate(proposal)
                deepest = min(p.deeper for p in tied)
                tied = [p for p in tied if p.deeper <= deepest + LOOKAHEAD_TIE]
                for proposal, compact in zip(tied, grid.compactness(tied), strict=True):
                    proposal.compact = float(compact)
            second = max(tied, key=lambda p: (p.compact, p.balance, -p.estimate))
            theta2 = self.scoped(box.volume, box.volume * second.estimate)
            if theta2 < self.lookahead_gain:
                if second is not first or trial.bound:
                    trial = self.evaluate(part, local, grid, second, bound=False)
                if not trial.noise_only and self.thick(trial):
                    trial.theta2 = theta2
                    self.accept(part, trial, "split_lookahead",
                                f"volume gain Θ = {trial.theta:.3f} ≥ {self.gain:.3f}, but the "
                                f"two-cut estimate Θ₂ = {theta2:.3f} < {self.lookahead_gain:.3f}")
                    return
        look = f" and two-cut estimate Θ₂ = {theta2:.3f} ≥ {self.lookahead_gain:.3f}" if (
            theta2 is not None) else ""
        sign = "=" if trial.bound is None else "≥"
        why = {None: "", "box": " (this box is too small a share of the whole)",
               "hulls": " (the halves' convex hulls)",
               "box_and_hull": " (one half's box, the other's convex hull)"}[trial.bound]
        self.record(part, trial.cut, code="gain_too_small", area_ratio=first.ratio,
                    gain=trial.theta, lookahead_gain=theta2,
                    reason=f"{trial.where}: volume gain Θ {sign} {trial.theta:.3f}{why} ≥ "
                    f"{self.gain:.3f}{look}; kept whole")
        self.final.append(part)

    @staticmethod
    def thick(trial: _Trial) -> bool:
        """A lookahead split may not peel off a layer thinner than
        :data:`LOOKAHEAD_MIN_THICKNESS`: on a single-view cloud that is one visible face of a
        solid, whose box is only as thick as the depth noise."""
        return all(box.extents.min() >= LOOKAHEAD_MIN_THICKNESS
                   for box, noise in zip(trial.fits, trial.noise, strict=True) if not noise)

    def scoped(self, before: float, after: float) -> float:
        """The volume gain of replacing volume ``before`` by ``after``, in this run's scope."""
        if self.scope == "box":
            return after / before
        total = before + sum(p.box.volume for p in self.final)
        total += sum(entry[2].box.volume for entry in self.queue)
        return (total - before + after) / total

    def evaluate(self, part: Part, local: np.ndarray, grid: _VoxelGrid, proposal, *,
                 bound: bool = True) -> _Trial:
        """Split ``part``'s points by a proposed cut and fit a box to each half (noise too: both
        halves count in Θ, so only a split that pays off drops anything — a far outlier
        cluster, not the end of a real part). With ``bound``, a split that cannot pass is
        turned down before its boxes are fitted — its Θ then a lower bound (:attr:`_Trial.bound`
        says from what): when even halves of no volume would leave Θ ≥ ``gain`` (a box that is
        a small share of the whole), when the convex hulls of the halves do (no box around
        a half is smaller than its hull), or the box of the half with the larger hull and the
        other's hull. The decision is the same as with the fits."""
        box = part.box
        offset = -float(box.half_extents[proposal.axis]) + proposal.k * grid.size
        normal = box.rotation[:, proposal.axis]
        cut = Cut(proposal.axis, offset, proposal.face, box.center + normal * offset, normal.copy())
        below = local[proposal.axis] < offset
        halves = (pick(part.indices, below), pick(part.indices, ~below))
        where = (f"cut normal to box axis {'xyz'[proposal.axis]} at {offset:+.4f} m "
                 f"(from the {proposal.face} grid, area ratio {proposal.ratio:.3f})")
        trial = _Trial(cut, halves, where, proposal.ratio)
        trial.noise = tuple(len(h) < self.min_points for h in halves)
        if trial.noise_only:
            return trial
        bound = bound and self.bound
        empty = self.scoped(box.volume, 0.0) if bound else 0.0  # halves of no volume
        if empty >= self.gain:
            trial.theta, trial.bound = empty, "box"
            return trial  # too small a share of the whole for any split of it to pass
        # Gathered once, for hull and fit (np.take: numpy's fancy indexing of the (3, N) array's
        # columns is some 6x slower, 0.36 against 0.06 ms for 30k points).
        columns = [np.take(self.columns, h, axis=1) for h in halves]
        searched = [search_hull(c) for c in columns]
        lowest = self.scoped(box.volume, sum(hull.volume for _, hull in searched))
        if bound and lowest >= self.gain:
            trial.theta, trial.bound = lowest, "hulls"
            return trial  # no boxes around the halves can be smaller than their hulls
        # The half with the larger hull first: when its box and the other's hull already
        # leave Θ ≥ gain, the other box need not be fitted.
        big = int(searched[1][1].volume > searched[0][1].volume)
        first = fit_hull(columns[big], *searched[big])
        lowest = self.scoped(box.volume, first.volume + searched[1 - big][1].volume)
        if bound and lowest >= self.gain:
            trial.theta, trial.bound = lowest, "box_and_hull"
            return trial
        other = fit_hull(columns[1 - big], *searched[1 - big])
        trial.fits = (first, other) if big == 0 else (other, first)
        trial.theta = self.scoped(box.volume, sum(b.volume for b in trial.fits))
        return trial

    def accept(self, part: Part, trial: _Trial, code: str, why: str) -> None:
        kept = [(b, h) for b, h, n in zip(trial.fits, trial.halves, trial.noise, strict=True)
                if not n]
        dropped = [h for h, n in zip(trial.halves, trial.noise, strict=True) if n]
        children = tuple(self.new_part(b, h).node for b, h in kept)
        self.dropped.extend(dropped)
        note = ""
        if dropped:
            note = (f"; {len(dropped[0])} points in a part below min_points {self.min_points} "
                    "dropped as noise")
        self.record(part, trial.cut, code=code, accepted=True, children=children,
                    dropped=sum(len(h) for h in dropped), area_ratio=trial.ratio,
                    gain=trial.theta, lookahead_gain=trial.theta2,
                    reason=f"{trial.where}: {why}; split into "
                    f"box{'es' if len(children) > 1 else ''} {', '.join(map(str, children))}{note}")


@dataclass
class _Trial:
    """A cut applied to a box's points: the halves, their boxes and the gains."""

    cut: Cut
    halves: tuple[np.ndarray, np.ndarray]
    where: str
    ratio: float
    noise: tuple[bool, bool] = (False, False)
    fits: tuple[Box, ...] = ()
    theta: float = math.inf
    theta2: float | None = None
    #: None: ``theta`` is from the fitted boxes; ``"box"``, ``"hulls"`` or ``"box_and_hull"``:
    #: it is a lower bound (see :meth:`_Splitter.evaluate`), and there are no fits.
    bound: str | None = None

    @property
    def noise_only(self) -> bool:
        return all(self.noise)


@dataclass
class _Proposal:
    """A candidate cut between voxel layers ``k - 1`` and ``k`` along box axis ``axis``:
    its 2D area ratio, its parts' voxel bounding volume over the box's (``single``) and, when
    asked, the two-cut estimate."""

    axis: int
    k: int
    face: str
    ratio: float
    single: float
    balance: float
    estimate: float = math.inf
    deeper: float = math.inf
    compact: float = 0.0


class _VoxelGrid:
    """The occupied voxels of one box's points, in its frame, and the cut search over them."""

    def __init__(self, local: np.ndarray, half: np.ndarray, size: float) -> None:
        self.size = size
        dims = np.maximum(np.ceil(2 * half / size - 1e-9).astype(np.int64), 1)
        self.counts = _voxel_counts(local, np.ascontiguousarray(half, dtype=float), 1.0 / size,
                                    dims)
        self.occupied = self.counts > 0
        self.cuts = _Cuts(self.occupied)
        self.fill = int(self.occupied.sum()) / self.cuts.whole

    def proposals(self) -> list[_Proposal]:
        return _propose(self.counts, self.cuts)

    def two_cut_estimates(self, proposals: list[_Proposal]) -> np.ndarray:
        """For each proposal ``(P,)``: its cut and then the best cut of each half, as voxel
        bounding volumes over the box's."""
        return _split_volumes(self.occupied, proposals) / self.cuts.whole

    def compactness(self, proposals: list[_Proposal]) -> np.ndarray:
        """For each proposal ``(P,)``: the larger of its two halves' fill ratios (occupied
        voxels over bounding voxels)."""
        halves = _halves(self.occupied, proposals)
        whole, _ = _best_volumes(halves)
        fill = halves.sum(axis=(1, 2, 3)) / np.maximum(whole, 1)
        return fill.reshape(-1, 2).max(axis=1)

    def three_cut_estimate(self, proposal: _Proposal) -> float:
        """This cut and then the best two cuts of each half (the tie-breaker of the lookahead)."""
        halves = np.split(self.counts, [proposal.k], axis=proposal.axis)
        return sum(_two_cut_volume(h) for h in halves) / self.cuts.whole


def _propose(counts: np.ndarray, cuts: _Cuts) -> list[_Proposal]:
    """Candidate cuts of a voxel block (point counts per voxel): per axis, the paper's
    minimum-area cut on each face grid that contains the axis, the cut at each grid's sharpest
    occupancy change, and the cut whose two parts have the smallest bounding volume."""
    out: dict[tuple[int, int], _Proposal] = {}
    # Points in layers [0, k] along each axis, the three axes end to end (one compiled pass).
    layers = _layer_sums(np.ascontiguousarray(counts, dtype=np.int64)).tolist()
    starts = np.cumsum([0, *counts.shape]).tolist()
    total = layers[starts[1] - 1] if counts.shape[0] else 0

    # Each axis's least ratio and greatest jump on each face grid and its least volume (the
    # first of equals, as np.argmin and np.argmax), in one compiled pass; the values as
    # Python floats.
    lows, highs, least = (a.tolist() for a in _cut_picks(cuts.ratios, cuts.jumps,
                                                          cuts.cut_volumes, cuts.starts))
    ratios, jumps, volumes = cuts.ratios.tolist(), cuts.jumps.tolist(), cuts.cut_volumes.tolist()
    first = cuts.starts.tolist()

    def add(axis, k, face, ratio):
        volume = volumes[first[axis] + k - 1]
        if (axis, k) in out or not math.isfinite(volume):
            return
        below = layers[starts[axis] + k - 1]
        out[(axis, k)] = _Proposal(
            axis, k, face, ratio, volume / cuts.whole, min(below, total - below) / total,
        )

    for axis in range(3):
        at = first[axis]
        if first[axis + 1] == at:
            continue
        grids = [f for f in range(3) if f != axis]  # its two face grids, as in cuts.faces
        best_face = None
        for j, face_axis in enumerate(grids):
            face = FACE_NAMES[2 * face_axis]
            k = lows[axis][j]
            if best_face is None or ratios[j][at + k] < best_face[2]:
                best_face = (k + 1, face, ratios[j][at + k])
            top = highs[axis][j]
            if jumps[j][at + top] > 0:
                add(axis, top + 1, face, ratios[j][at + top])
        if best_face is not None and math.isfinite(best_face[2]):
            add(axis, *best_face)
        k = least[axis]
        add(axis, k + 1, FACE_NAMES[2 * grids[0]], min(ratios[0][at + k], ratios[1][at + k]))
    return list(out.values())


def _two_cut_volume(counts: np.ndarray) -> float:
    """The smallest bounding volume (voxels) of a block reachable with at most two levels of
    cuts: uncut, one cut, or one of its proposals followed by the best cut of each half."""
    occupied = counts > 0
    if not occupied.any():
        return 0.0
    cuts = _Cuts(occupied)
    best = cuts.best_volume()
    proposals = _propose(counts, cuts)
    if proposals:
        best = min(best, float(_split_volumes(occupied, proposals).min()))
    return best


def _split_volumes(occupied: np.ndarray, proposals: list[_Proposal]) -> np.ndarray:
    """For each proposal ``(P,)``: the bounding volume (voxels) of its cut followed by the
    best cut of each half."""
    _, best = _best_volumes(_halves(occupied, proposals))
    return best.reshape(-1, 2).sum(axis=1)


def _halves(occupied: np.ndarray, proposals: list[_Proposal]) -> np.ndarray:
    """The two halves of a voxel block that each proposal's cut leaves, as blocks of its own
    shape with the other half's layers emptied, ``(2P, ...)``: proposal ``i``'s below the cut
    at ``2i``, above it at ``2i + 1`` (an emptied layer changes no span: the same volumes as
    the halves cut out)."""
    blocks = np.repeat(occupied[None], 2 * len(proposals), axis=0)
    for i, proposal in enumerate(proposals):
        above = [slice(None)] * 3
        above[proposal.axis] = slice(proposal.k, None)
        below = [slice(None)] * 3
        below[proposal.axis] = slice(None, proposal.k)
        blocks[(2 * i, *above)] = False
        blocks[(2 * i + 1, *below)] = False
    return blocks


def _best_volumes(blocks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For many voxel blocks of one shape at once, ``blocks (B, n0, n1, n2)``: each one's
    bounding volume (:attr:`_Cuts.whole`) and the smaller of that and its best single cut's
    (:meth:`_Cuts.best_volume`), ``(B,)`` each."""
    whole, _, _, _, _, _, volumes = _cut_tables(np.ascontiguousarray(blocks))
    best = whole.astype(float)
    if volumes.shape[1]:
        best = np.minimum(best, volumes.min(axis=1))
    return whole, best


class _Cuts:
    """Every axis-aligned cut of a voxel block at once (:func:`_cut_tables`):
    ``volumes[axis]`` holds the parts' summed bounding volume (voxels) for every cut,
    ``faces[axis]`` the 2D area ratio and occupancy jump of every cut on each of the two grids,
    ``whole`` the block's bounding volume.
    """

    def __init__(self, occupied: np.ndarray) -> None:
        whole, extent, parts, spans, across, jumps, volumes = _cut_tables(
            np.ascontiguousarray(occupied[None]))
        self.whole = int(whole[0])
        # Every cut's area ratio on both of its face grids at once ((2, C): the parts' summed
        # areas over the whole's on that grid), then each axis's cuts.
        n0, n1, n2 = (max(n - 1, 0) for n in occupied.shape)  # each axis's cuts
        axis_of = np.repeat(np.arange(3), [n0, n1, n2])
        area = parts[0, 0] * spans[:, 0, 0] + parts[1, 0] * spans[:, 1, 0]
        ratios = np.where((parts[0, 0] == 0) | (parts[1, 0] == 0), np.inf,
                          area / np.maximum(extent[0, axis_of] * across[:, 0, axis_of], 1))
        #: Every cut's ratios and jumps on its two face grids ``(2, C)``, its volume ``(C,)``,
        #: and where each axis's cuts start in them ``(4,)``.
        self.ratios, self.jumps, self.cut_volumes = ratios, jumps[:, 0], volumes[0]
        self.starts = np.array([0, n0, n0 + n1, n0 + n1 + n2])

    def _axis(self, axis: int) -> slice:
        return slice(int(self.starts[axis]), int(self.starts[axis + 1]))

    @property
    def volumes(self) -> list[np.ndarray]:
        """Each axis's cuts' volumes."""
        return [self.cut_volumes[self._axis(axis)] for axis in range(3)]

    @property
    def faces(self) -> list[list[tuple[int, np.ndarray, np.ndarray]]]:
        """Each axis's two face grids: the grid's other axis, its cuts' ratios and jumps."""
        return [[(face_axis, self.ratios[j, self._axis(axis)], self.jumps[j, self._axis(axis)])
                 for j, face_axis in enumerate(f for f in range(3) if f != axis)]
                for axis in range(3)]

    def best_volume(self) -> int:
        """The smaller of the block's bounding volume and the best single cut's."""
        best = float(self.whole)
        if len(self.cut_volumes):
            best = min(best, float(self.cut_volumes.min()))
        return best


# --- Compiled loops (boxgrasp.compiled) -----------------------------------------------------


@compiled("Tuple((i8[:, ::1], i8[:, ::1], i8[::1]))(f8[:, ::1], f8[:, ::1], f8[::1], i8[::1])")
def _cut_picks(ratios, jumps, volumes, starts):  # pragma: no cover - compiled; see _propose
    """For each axis (its cuts ``starts[a]:starts[a + 1]`` of ``ratios, jumps (2, C)`` and
    ``volumes (C,)``): the cut of the least ratio and of the greatest jump on each face grid
    ``(3, 2)``, and of the least volume ``(3,)``, counted from the axis's first cut; the first
    of equal values, as np.argmin and np.argmax (0 for an axis with no cut)."""
    lows = np.zeros((3, 2), dtype=np.int64)
    highs = np.zeros((3, 2), dtype=np.int64)
    least = np.zeros(3, dtype=np.int64)
    for a in range(3):
        s0, s1 = starts[a], starts[a + 1]
        for j in range(2):
            lo, hi = s0, s0
            for c in range(s0 + 1, s1):
                if ratios[j, c] < ratios[j, lo]:
                    lo = c
                if jumps[j, c] > jumps[j, hi]:
                    hi = c
            lows[a, j], highs[a, j] = lo - s0, hi - s0
        best = s0
        for c in range(s0 + 1, s1):
            if volumes[c] < volumes[best]:
                best = c
        least[a] = best - s0
    return lows, highs, least


@compiled("i8[::1](i8[:, :, ::1])")
def _layer_sums(counts):  # pragma: no cover - compiled; see _propose
    """The running sums of ``counts (n0, n1, n2)`` over the layers along each axis, the
    three axes end to end ``(n0 + n1 + n2,)``: ``np.cumsum(counts.sum(axis=(1, 2)))``, then
    those of axes 1 and 2."""
    n0, n1, n2 = counts.shape
    sums = np.zeros(n0 + n1 + n2, dtype=np.int64)
    for i in range(n0):
        for j in range(n1):
            for k in range(n2):
                c = counts[i, j, k]
                sums[i] += c
                sums[n0 + j] += c
                sums[n0 + n1 + k] += c
    for start, n in ((0, n0), (n0, n1), (n0 + n1, n2)):
        for i in range(1, n):
            sums[start + i] += sums[start + i - 1]
    return sums


@compiled("i8[:, :, ::1](f8[:, ::1], f8[::1], f8, i8[::1])")
def _voxel_counts(local, half, inverse, dims):  # pragma: no cover - compiled; see _VoxelGrid
    """Points per voxel ``dims`` of ``local (3, N)`` (box frame, centred, half extents
    ``half``), voxel edge ``1 / inverse``; a point on or past a face counts in the voxel
    inside it."""
    counts = np.zeros((dims[0], dims[1], dims[2]), dtype=np.int64)
    cell = np.empty(3, dtype=np.int64)
    for i in range(local.shape[1]):
        for k in range(3):
            c = int((local[k, i] + half[k]) * inverse)  # truncated, as a cast to int32
            cell[k] = min(max(c, 0), dims[k] - 1)
        counts[cell[0], cell[1], cell[2]] += 1
    return counts


@compiled("Tuple((i8[::1], i8[:, ::1], i8[:, :, ::1], i8[:, :, :, ::1], i8[:, :, ::1], "
          "f8[:, :, ::1], f8[:, ::1]))(b1[:, :, :, ::1])")
def _cut_tables(blocks):  # pragma: no cover - compiled; see _Cuts
    """Every axis-aligned cut of each voxel block ``blocks (B, n0, n1, n2)`` at once, from
    its three 2D projections (the paper's projection grids). The cuts of all three axes are
    laid end to end, ``C = (n0 - 1) + (n1 - 1) + (n2 - 1)``: cut ``k`` of an axis leaves the
    layers ``[0, k]`` and ``[k + 1, n)``. The two face grids that contain an axis are the
    projections along the other two axes, the lower-numbered first (``j`` = 0, 1); each has
    the axis and one more, the span axis. Returns, per block:

    - ``whole (B,)``: its bounding volume (voxels), ``extent (B, 3)``: its occupied span
      along each axis;
    - ``parts (2, B, C)``: the occupied span along the cut axis of the part below and above;
    - ``spans (2, 2, B, C)``: on face grid ``j``, the occupied span along its span axis of
      the part below and above; ``across (2, B, 3)``: of the whole;
    - ``jumps (2, B, C)``: on face grid ``j``, the change of its occupied cells from layer
      ``k`` to ``k + 1``, over the grid's size along its span axis;
    - ``volumes (B, C)``: the two parts' summed bounding volume (inf where one is empty).
    """
    count, n0, n1, n2 = blocks.shape
    n = np.array([n0, n1, n2])
    start = np.array([0, max(n0 - 1, 0), max(n0 - 1, 0) + max(n1 - 1, 0)])
    cuts = max(n0 - 1, 0) + max(n1 - 1, 0) + max(n2 - 1, 0)
    whole = np.zeros(count, dtype=np.int64)
    extent = np.zeros((count, 3), dtype=np.int64)
    parts = np.zeros((2, count, cuts), dtype=np.int64)
    spans = np.zeros((2, 2, count, cuts), dtype=np.int64)
    across = np.zeros((2, count, 3), dtype=np.int64)
    jumps = np.zeros((2, count, cuts))
    volumes = np.full((count, cuts), np.inf)
    size = max(n0, n1, n2)
    low = np.empty((3, 3, size), dtype=np.int64)  # [axis, span axis, layer]: least index
    high = np.empty((3, 3, size), dtype=np.int64)  # ... greatest index (-1: layer empty)
    cells = np.empty((3, 3, size), dtype=np.int64)  # ... occupied cells of the projection
    seen = np.empty((3, n0, n1, n2), dtype=np.bool_)
    for b in range(count):
        for a in range(3):
            for t in range(3):
                low[a, t, :] = n[t]
                high[a, t, :] = -1
                cells[a, t, :] = 0
        # A cell of the projection along axis f is counted once: at its first voxel.
        seen[:] = False
        for i0 in range(n0):
            for i1 in range(n1):
                for i2 in range(n2):
                    if not blocks[b, i0, i1, i2]:
                        continue
                    index = (i0, i1, i2)
                    for a in range(3):
                        for t in range(3):
                            if t != a:
                                low[a, t, index[a]] = min(low[a, t, index[a]], index[t])
                                high[a, t, index[a]] = max(high[a, t, index[a]], index[t])
                    for f in range(3):
                        # the first voxel of this projection cell along f: (index with f = 0)
                        first = (0 if f == 0 else i0, 0 if f == 1 else i1, 0 if f == 2 else i2)
                        if not seen[f, first[0], first[1], first[2]]:
                            seen[f, first[0], first[1], first[2]] = True
                            for a in range(3):
                                if a != f:
                                    cells[a, 3 - a - f, index[a]] += 1
        for a in range(3):
            # The occupied layers along a: the span of the whole and of both parts of each cut.
            first, last = n[a], -1
            for i in range(n[a]):
                if high[a, (a + 1) % 3, i] >= 0:
                    first, last = min(first, i), max(last, i)
            extent[b, a] = max(0, last - first + 1)
            lo, hi = n[a], -1
            for k in range(n[a] - 1):
                if high[a, (a + 1) % 3, k] >= 0:
                    lo, hi = min(lo, k), max(hi, k)
                parts[0, b, start[a] + k] = max(0, hi - lo + 1)
            lo, hi = n[a], -1
            for k in range(n[a] - 1, 0, -1):
                if high[a, (a + 1) % 3, k] >= 0:
                    lo, hi = min(lo, k), max(hi, k)
                parts[1, b, start[a] + k - 1] = max(0, hi - lo + 1)
            j = 0
            for f in range(3):
                if f == a:
                    continue
                t = 3 - a - f  # the span axis of the projection along f
                lo, hi = n[t], -1
                for k in range(n[a]):
                    lo, hi = min(lo, low[a, t, k]), max(hi, high[a, t, k])
                    if k < n[a] - 1:
                        spans[j, 0, b, start[a] + k] = max(0, hi - lo + 1)
                across[j, b, a] = max(0, hi - lo + 1)
                lo, hi = n[t], -1
                for k in range(n[a] - 1, 0, -1):
                    lo, hi = min(lo, low[a, t, k]), max(hi, high[a, t, k])
                    spans[j, 1, b, start[a] + k - 1] = max(0, hi - lo + 1)
                for k in range(n[a] - 1):
                    jumps[j, b, start[a] + k] = abs(cells[a, t, k + 1] - cells[a, t, k]) / n[t]
                j += 1
        whole[b] = extent[b, 0] * extent[b, 1] * extent[b, 2]
        for a in range(3):
            # the two face grids of axis a, in order: f0 < f1 (both != a)
            for k in range(n[a] - 1):
                c = start[a] + k
                below, above = parts[0, b, c], parts[1, b, c]
                if below > 0 and above > 0:
                    volumes[b, c] = (below * spans[0, 0, b, c] * spans[1, 0, b, c]
                                     + above * spans[0, 1, b, c] * spans[1, 1, b, c])
    return whole, extent, parts, spans, across, jumps, volumes
