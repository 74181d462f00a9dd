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
        local = box.rotation.T @ self.columns[:, part.indices]
        local -= (box.rotation.T @ box.center)[:, None]
        cells = int(np.clip(math.isqrt(part.count) // 2, 8, self.grid_cells))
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
        columns = [self.columns[:, h] for h in halves]  # gathered once, for hull and fit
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
        dims = np.maximum(np.ceil(2 * half / size - 1e-9).astype(int), 1)
        flat = np.zeros(local.shape[1], dtype=np.int64)
        for k in range(3):
            index = ((local[k] + float(half[k])) * (1.0 / size)).astype(np.int32)
            np.clip(index, 0, dims[k] - 1, out=index)
            flat *= int(dims[k])
            flat += index
        self.counts = np.bincount(flat, minlength=int(np.prod(dims))).reshape(tuple(dims))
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
    total = int(counts.sum())
    out: dict[tuple[int, int], _Proposal] = {}

    def add(axis, k, face, ratio):
        if (axis, k) in out or not np.isfinite(cuts.volumes[axis][k - 1]):
            return
        layers = counts.sum(axis=tuple(a for a in range(3) if a != axis))
        below = int(layers[:k].sum())
        out[(axis, k)] = _Proposal(
            axis, k, face, float(ratio), float(cuts.volumes[axis][k - 1] / cuts.whole),
            min(below, total - below) / total,
        )

    for axis in range(3):
        if len(cuts.volumes[axis]) == 0:
            continue
        best_face = None
        for face_axis, ratios, jumps in cuts.faces[axis]:
            face = FACE_NAMES[2 * face_axis]
            k = int(np.argmin(ratios))
            if best_face is None or ratios[k] < best_face[2]:
                best_face = (k + 1, face, ratios[k])
            j = int(np.argmax(jumps))
            if jumps[j] > 0:
                add(axis, j + 1, face, ratios[j])
        if best_face is not None and np.isfinite(best_face[2]):
            add(axis, *best_face)
        k = int(np.argmin(cuts.volumes[axis]))
        ratio = min(r[k] for _, r, _ in cuts.faces[axis])
        add(axis, k + 1, FACE_NAMES[2 * cuts.faces[axis][0][0]], ratio)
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
    _, _, volumes, whole = _cut_volumes(blocks)
    best = whole.astype(float)
    for along in volumes:
        if along.shape[1]:
            best = np.minimum(best, along.min(axis=1))
    return whole, best


def _cut_volumes(blocks: np.ndarray):
    """Every axis-aligned cut of each voxel block ``blocks (B, n0, n1, n2)`` at once, from its
    three 2D projections. For the cut before layer ``k + 1`` along an axis, the two parts'
    bounding boxes follow from prefix and suffix minima/maxima of each column's occupied range
    in the two face grids that contain that axis (the paper's projection grids). Per axis:
    its layers' spans (:func:`_layer_spans`), its two face grids ``(face_axis, grid (B, n_axis,
    m), spans (_ranges))`` with the axis first, and the parts' summed bounding volume (voxels;
    inf where a part is empty) for every cut, ``(B, n_axis - 1)``; and each block's bounding
    volume ``(B,)``."""
    projections = [blocks.any(axis=1 + a) for a in range(3)]  # (B, ., .) along axis a
    # The 1D occupancy along each axis, its span and its parts' spans for every cut.
    along = (projections[2].any(axis=2), projections[2].any(axis=1),
             projections[0].any(axis=1))
    layers = [_layer_spans(filled) for filled in along]
    whole = layers[0][0][0] * layers[1][0][0] * layers[2][0][0]
    grids, volumes = [], []
    for axis in range(3):
        parts_a, parts_b = layers[axis][1]
        faces = []
        for face_axis in range(3):
            if face_axis == axis:
                continue
            grid = projections[face_axis]
            # `grid` spans the two axes other than face_axis; put `axis` first.
            if 3 - face_axis - axis < axis:
                grid = grid.transpose(0, 2, 1)
            faces.append((face_axis, grid, _ranges(grid)))
        (_, _, first), (_, _, second) = faces
        volumes.append(np.where((parts_a == 0) | (parts_b == 0), np.inf,
                                parts_a * first[0] * second[0]
                                + parts_b * first[1] * second[1]))
        grids.append(faces)
    return layers, grids, volumes, whole


class _Cuts:
    """Every axis-aligned cut of a voxel block at once (:func:`_cut_volumes`):
    ``volumes[axis]`` holds the parts' summed bounding volume (voxels) for every cut,
    ``faces[axis]`` the 2D area ratio and occupancy jump of every cut on each of the two grids,
    ``whole`` the block's bounding volume.
    """

    def __init__(self, occupied: np.ndarray) -> None:
        layers, grids, volumes, whole = _cut_volumes(occupied[None])
        self.whole = int(whole[0])
        self.volumes: list[np.ndarray] = [along[0] for along in volumes]
        self.faces: list[list[tuple[int, np.ndarray, np.ndarray]]] = []
        for axis in range(3):
            span, (parts_a, parts_b) = layers[axis]
            parts_a, parts_b = parts_a[0], parts_b[0]
            empty = (parts_a == 0) | (parts_b == 0)
            ratios_jumps = []
            for face_axis, grid, (low, high, across) in grids[axis]:
                area = parts_a * low[0] + parts_b * high[0]
                ratios = np.where(empty, np.inf, area / max(span[0][0] * across[0], 1))
                jumps = np.abs(np.diff(grid[0].sum(axis=1))) / grid.shape[2]
                ratios_jumps.append((face_axis, ratios, jumps))
            self.faces.append(ratios_jumps)

    def best_volume(self) -> int:
        """The smaller of the block's bounding volume and the best single cut's."""
        best = float(self.whole)
        for volumes in self.volumes:
            if len(volumes):
                best = min(best, float(volumes.min()))
        return best


def _layer_spans(filled: np.ndarray):
    """For a 1D occupancy ``(n,)``: ``(whole_span,), (span_a (n-1,), span_b (n-1,))`` — the
    occupied span of the whole and of parts ``[0, k]`` and ``[k + 1, n)`` for every cut.
    Leading axes ``(..., n)`` are blocks of their own (:func:`_cut_volumes`)."""
    n = filled.shape[-1]
    index = np.arange(n)
    first = np.where(filled, index, n)
    last = np.where(filled, index, -1)
    whole = (np.maximum(0, last.max(axis=-1) - first.min(axis=-1) + 1) if n
             else np.zeros(filled.shape[:-1], dtype=int))
    a = (np.maximum.accumulate(last, axis=-1)[..., :-1]
         - np.minimum.accumulate(first, axis=-1)[..., :-1] + 1)
    b = (np.maximum.accumulate(last[..., ::-1], axis=-1)[..., ::-1][..., 1:]
         - np.minimum.accumulate(first[..., ::-1], axis=-1)[..., ::-1][..., 1:] + 1)
    return (whole,), (np.maximum(a, 0), np.maximum(b, 0))


def _ranges(grid: np.ndarray):
    """Occupied span along the second axis of a 2D grid ``(n, m)``, for parts ``[0, k]`` and
    ``[k + 1, n)`` of every cut along the first axis, and for the whole grid. Leading axes
    ``(..., n, m)`` are grids of their own (:func:`_cut_volumes`)."""
    n, m = grid.shape[-2:]
    filled = grid.any(axis=-1)
    low = np.where(filled, np.argmax(grid, axis=-1), m)
    high = np.where(filled, m - 1 - np.argmax(grid[..., ::-1], axis=-1), -1)
    a = np.maximum.accumulate(high, axis=-1) - np.minimum.accumulate(low, axis=-1) + 1
    b = (np.maximum.accumulate(high[..., ::-1], axis=-1)[..., ::-1][..., 1:]
         - np.minimum.accumulate(low[..., ::-1], axis=-1)[..., ::-1][..., 1:] + 1)
    return (np.maximum(a[..., :-1], 0), np.maximum(b, 0),
            np.maximum(a[..., -1], 0) if n else 0)
