"""The data budget: onboard storage and the downlink queue that empties it during windows.

Two resources decide a real imaging plan besides time and distance: how many bytes the rover
can hold, and when it can send them home. An instance with a data budget
(:attr:`planner.problem.Instance.has_data_budget`) gives every image a size
(``image_size_B``), the rover a storage (``storage_B``) and the mission its downlink windows
(``downlink_start_s``, ``downlink_end_s``, ``downlink_rate_B_per_s``: non-overlapping, sorted,
clipped to the mission span; ``downlink_via`` says earth or relay, for reports).

The model, stated once:

- **When an image is stored.** Image ``j`` of a visit (the instance's order) is stored when its
  slot of the imaging ends: ``start_s + (j + 1) * node_service_s / n_images`` (its exposure
  starts at ``start_s + j * ...``, :mod:`planner.image_time`).
- **The queue** is first in, first out, served at the rate of the window open at the moment
  (nothing between windows). Only the total backlog matters for a FIFO queue: between two
  images the backlog falls by what the link could send, never below zero, so the state of the
  queue is one pair (time, backlog) and appending an image is O(log W).
- **Storage** at every moment is the backlog; it peaks just after an image is stored, so an
  image *overflows* when the backlog just after it exceeds ``storage_B``
  (:data:`planner.feasibility.rules.TOLERANCE` bytes of slack).
- **Arrival.** An image arrives when its last byte is sent: the first moment the link has sent
  everything ahead of it and itself, ``C^-1(C(t) + backlog)`` with ``C`` the link's cumulative
  capacity. An image that would arrive after the last window has not arrived (``inf``).
- A mission state's ``stored_B`` is a backlog at ``state.t_s`` ahead of everything a plan
  takes; the link's capacity before ``state.t_s`` is spent (or lost) already.

With no data budget nothing here is consulted: every rule and score is what it was.
"""

from __future__ import annotations

import bisect
import math
import weakref
from dataclasses import dataclass

import numpy as np

#: Slack of a byte comparison (the same spirit as the time lines' tolerance).
BYTES_TOLERANCE = 1e-6

#: ``Instance.downlink_via`` codes.
VIA_NAMES = ("earth", "relay")


@dataclass(frozen=True, eq=False)
class Link:
    """The downlink windows as a cumulative capacity ``C(t)`` (bytes the link can send by t).

    Attributes
    ----------
    start_s, end_s, rate_B_per_s : (W,) float
        The windows, sorted and disjoint; seconds since mission start, bytes per second.
    """

    start_s: tuple[float, ...]
    end_s: tuple[float, ...]
    rate_B_per_s: tuple[float, ...]
    before_B: tuple[float, ...]  # C at each window's start

    @staticmethod
    def of(start_s: np.ndarray, end_s: np.ndarray, rate_B_per_s: np.ndarray) -> Link:
        """The link of the given windows (``ValueError`` unless sorted, disjoint, positive)."""
        s, e, r = (tuple(float(x) for x in np.asarray(a, dtype=float).ravel())
                   for a in (start_s, end_s, rate_B_per_s))
        if not len(s) == len(e) == len(r):
            raise ValueError("downlink windows: start, end and rate differ in length")
        for i in range(len(s)):
            if not (math.isfinite(s[i]) and math.isfinite(e[i]) and e[i] > s[i]):
                raise ValueError(f"downlink window {i}: end {e[i]} s must be after start {s[i]} s")
            if not (math.isfinite(r[i]) and r[i] > 0):
                raise ValueError(f"downlink window {i}: rate {r[i]} B/s must be > 0")
            if i and s[i] < e[i - 1]:
                raise ValueError(f"downlink window {i} starts at {s[i]} s, before window "
                                 f"{i - 1} ends at {e[i - 1]} s (sorted, disjoint windows)")
        before, acc = [], 0.0
        for i in range(len(s)):
            before.append(acc)
            acc += (e[i] - s[i]) * r[i]
        return Link(s, e, r, tuple(before))

    @property
    def total_B(self) -> float:
        """Everything the link can send in the whole mission."""
        if not self.start_s:
            return 0.0
        return self.before_B[-1] + (self.end_s[-1] - self.start_s[-1]) * self.rate_B_per_s[-1]

    def capacity_B(self, t_s: float) -> float:
        """``C(t)``: the bytes the link can send from the mission start to ``t_s``."""
        w = bisect.bisect_right(self.start_s, t_s) - 1
        if w < 0:
            return 0.0
        return self.before_B[w] + (min(t_s, self.end_s[w]) - self.start_s[w]) * self.rate_B_per_s[w]

    def time_of_capacity_s(self, x_B: float) -> float:
        """The first moment ``C(t) >= x_B`` (``inf`` when the link never sends that much)."""
        if x_B <= 0:
            return -math.inf
        if x_B > self.total_B + BYTES_TOLERANCE:
            return math.inf
        w = max(bisect.bisect_left(self.before_B, x_B) - 1, 0)
        return min(self.start_s[w] + (x_B - self.before_B[w]) / self.rate_B_per_s[w],
                   self.end_s[w])

    def sent_between_B(self, t0_s: float, t1_s: float) -> float:
        """What the link can send in ``[t0_s, t1_s]``."""
        return max(self.capacity_B(t1_s) - self.capacity_B(t0_s), 0.0)


@dataclass(frozen=True)
class Queue:
    """The downlink queue at one moment: ``backlog_B`` bytes stored at ``t_s``."""

    t_s: float
    backlog_B: float

    def at(self, link: Link, t_s: float) -> Queue:
        """The queue at a later ``t_s``, the link having sent what it could meanwhile."""
        if t_s <= self.t_s:
            return self
        return Queue(t_s, max(self.backlog_B - link.sent_between_B(self.t_s, t_s), 0.0))

    def add(self, link: Link, t_s: float, size_B: float) -> Queue:
        """The queue just after an image of ``size_B`` is stored at ``t_s`` (not before now)."""
        q = self.at(link, t_s)
        return Queue(q.t_s, q.backlog_B + size_B)

    def arrival_s(self, link: Link) -> float:
        """When the last byte now in the queue arrives (``inf``: never, in this mission)."""
        if self.backlog_B <= BYTES_TOLERANCE:
            return self.t_s
        return link.time_of_capacity_s(link.capacity_B(self.t_s) + self.backlog_B)


@dataclass(frozen=True, eq=False)
class Downlink:
    """The queue's history over a plan's images, in the order they are stored.

    Attributes
    ----------
    image, visit : (A,) int
        Global image index and index of its visit in the plan.
    stored_s : (A,) float
        When each image is stored (its imaging slot ends).
    storage_B : (A,) float
        The storage used just after each image is stored (the backlog).
    arrive_s : (A,) float
        When each image arrives (its last byte sent); ``inf`` if never in this mission.
    overflow : int
        Index (into the arrays) of the first image that overflows the storage, -1 for none.
    """

    image: np.ndarray
    visit: np.ndarray
    stored_s: np.ndarray
    storage_B: np.ndarray
    arrive_s: np.ndarray
    overflow: int

    @property
    def arrived(self) -> np.ndarray:
        """(A,) bool: the image arrives within the mission."""
        return np.isfinite(self.arrive_s)

    @property
    def peak_B(self) -> float:
        """The most storage ever used (0 with no images)."""
        return float(self.storage_B.max()) if self.storage_B.size else 0.0


_LINKS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def link_of(instance) -> Link:
    """The instance's downlink windows as a :class:`Link` (cached per instance)."""
    link = _LINKS.get(instance)
    if link is None:
        link = _LINKS[instance] = Link.of(instance.downlink_start_s, instance.downlink_end_s,
                                          instance.downlink_rate_B_per_s)
    return link


def add_visit(instance, queue: Queue, node: int, start_s: float,
              link: Link | None = None) -> Queue | None:
    """The queue after a visit to ``node`` starting at ``start_s``, or ``None`` if one of its
    images overflows the storage (the incremental form of :func:`downlink_of`)."""
    link = link if link is not None else link_of(instance)
    ids, times = image_slots(instance, node, start_s)
    storage = float(instance.storage_B) + BYTES_TOLERANCE
    sizes = instance.image_size_B
    for img, t in zip(ids.tolist(), times.tolist(), strict=True):
        queue = queue.add(link, t, float(sizes[img]))
        if queue.backlog_B > storage:
            return None
    return queue


def image_slots(instance, node: int, start_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The global images of a visit to ``node`` starting at ``start_s`` and when each is stored."""
    ims = instance.images_of(int(node))
    n_img = ims.stop - ims.start
    each_s = float(instance.node_service_s[int(node)]) / max(1, n_img)
    return (np.arange(ims.start, ims.stop, dtype=np.int64),
            float(start_s) + np.arange(1, n_img + 1) * each_s)


def downlink_of(instance, visits, *, t0_s: float = 0.0, backlog_B: float = 0.0,
                link: Link | None = None) -> Downlink:
    """The queue over the images of ``visits`` (objects with ``node`` and ``start_s``).

    Parameters
    ----------
    instance : Instance
        With a data budget (``image_size_B``, ``storage_B``, the windows).
    visits : sequence of Visit
        In plan order.
    t0_s, backlog_B : float
        The queue before the first image (a mission state's time and ``stored_B``).
    link : Link, optional
        Windows to use instead of the instance's (a mission in which a window was lost).
    """
    link = link if link is not None else link_of(instance)
    sizes = instance.image_size_B
    storage = float(instance.storage_B)
    q = Queue(float(t0_s), float(backlog_B))
    image: list[int] = []
    visit: list[int] = []
    stored: list[float] = []
    used: list[float] = []
    arrive: list[float] = []
    overflow = -1
    for i, v in enumerate(visits):
        ids, times = image_slots(instance, v.node, v.start_s)
        for img, t in zip(ids.tolist(), times.tolist(), strict=True):
            q = q.add(link, t, float(sizes[img]))
            if overflow < 0 and q.backlog_B > storage + BYTES_TOLERANCE:
                overflow = len(image)
            image.append(img)
            visit.append(i)
            stored.append(q.t_s)
            used.append(q.backlog_B)
            arrive.append(q.arrival_s(link))
    return Downlink(np.asarray(image, dtype=np.int64), np.asarray(visit, dtype=np.int64),
                    np.asarray(stored, dtype=float), np.asarray(used, dtype=float),
                    np.asarray(arrive, dtype=float), overflow)


def overflow_message(instance, dl: Downlink, visits) -> str:
    """The checker's sentence for ``dl``'s first overflow ("" when none)."""
    if dl.overflow < 0:
        return ""
    k = dl.overflow
    i = int(dl.visit[k])
    n = int(visits[i].node)
    return (f"visit {i} (node {n}, site {instance.site_names[int(instance.node_site[n])]}): "
            f"image {int(dl.image[k])} stored at {dl.stored_s[k]:.3f} s brings the storage to "
            f"{dl.storage_B[k]:.0f} B, over storage_B {float(instance.storage_B):.0f} B "
            f"({float(instance.image_size_B[int(dl.image[k])]):.0f} B for the image)")


def degraded(link: Link, spans: list[tuple[float, float, float]]) -> Link:
    """``link`` with its rate multiplied by ``factor`` during each ``(start_s, end_s, factor)``
    (0: the window is lost there): the link a mission really had when windows were lost or
    sent less than planned. Overlapping spans multiply."""
    cuts = sorted({*link.start_s, *link.end_s, *(t for a, b, _ in spans for t in (a, b))})
    start: list[float] = []
    end: list[float] = []
    rate: list[float] = []
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        mid = 0.5 * (a + b)
        w = bisect.bisect_right(link.start_s, mid) - 1
        if w < 0 or mid >= link.end_s[w]:
            continue
        r = link.rate_B_per_s[w]
        for s0, s1, factor in spans:
            if s0 <= mid < s1:
                r *= factor
        if r <= 0:
            continue
        if end and end[-1] == a and rate[-1] == r:  # one window, not pieces
            end[-1] = b
        else:
            start.append(a)
            end.append(b)
            rate.append(r)
    return Link.of(np.array(start), np.array(end), np.array(rate))
