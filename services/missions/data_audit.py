"""The data budget of a flown mission: what was stored, what arrived home, what a lost window cost.

A scenario with a data budget (``[data]``, :mod:`planner.downlink`) sends images home only
during downlink windows, and the ground's model can use an image only once it has arrived. From
the rover's log (every image report, with the true time of its exposure) this replays the
rover's storage twice with the planner's queue model:

- **as flown**: the windows the mission really had (the instance's, less what the
  ``downlink_lost`` faults took: :func:`services.onboard.faults.flown_link`);
- **as planned**: the instance's windows, for the same images.

The value of the views of the images that arrived as flown is the mission's value; the value
they would have had with every window as planned, less that, is the **value lost to the
downlink faults** (images taken but never home, or home after the mission). Images the rover
discarded for want of storage (reason ``storage_full``) were never stored and count in neither.
The peak storage as flown is the check that the storage never overflowed.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from planner.downlink import BYTES_TOLERANCE, Link, Queue, link_of
from planner.problem import Instance
from planner.scoring import score_route
from schemas.messages import ImageReport
from services.onboard.faults import ResolvedFault, flown_link
from services.onboard.mission_state import build_mission_state


def _image_index(inst: Instance, image_id: str) -> int:
    """The instance image of a rover image id ``n<node>-i<local>`` (-1 if it names none)."""
    try:
        node_s, local_s = image_id[1:].split("-i")
        node, local = int(node_s), int(local_s)
    except ValueError:
        return -1
    if not 0 <= node < inst.n_nodes:
        return -1
    sl = inst.images_of(node)
    return sl.start + local if 0 <= local < sl.stop - sl.start else -1


def stored_images(inst: Instance, images: Sequence[tuple[Any, ImageReport]]
                  ) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """(image (A,), stored_s (A,), report indices) of the images the rover kept, in the order
    it stored them: each when its imaging slot ended (its exposure start plus the slot, as the
    rover stores it). ``images`` is the log's ``(row, report)`` list; ``row.t_s`` is true time."""
    image, stored, which = [], [], []
    for k, (row, rep) in enumerate(images):
        if rep.patches and all(p.reason == "storage_full" for p in rep.patches):
            continue  # discarded as taken: never stored
        i = _image_index(inst, rep.image_id)
        if i < 0:
            continue
        node = int(np.searchsorted(inst.node_image_ptr, i, side="right") - 1)
        sl = inst.images_of(node)
        slot_s = float(inst.node_service_s[node]) / max(1, sl.stop - sl.start)
        image.append(i)
        stored.append(float(row.t_s) + slot_s)
        which.append(k)
    order = np.argsort(np.asarray(stored, dtype=float), kind="stable")
    return (np.asarray(image, dtype=np.int64)[order], np.asarray(stored, dtype=float)[order],
            [which[int(j)] for j in order])


def replay(inst: Instance, link: Link, image: np.ndarray, stored_s: np.ndarray
           ) -> tuple[np.ndarray, float]:
    """(arrive_s (A,), peak storage) of the images stored at ``stored_s`` over ``link``."""
    q = Queue(0.0, 0.0)
    arrive, peak = [], 0.0
    for i, t in zip(image.tolist(), stored_s.tolist(), strict=True):
        q = q.add(link, t, float(inst.image_size_B[i]))
        peak = max(peak, q.backlog_B)
        arrive.append(q.arrival_s(link))
    return np.asarray(arrive, dtype=float), peak


def _value(inst: Instance, images: Sequence[tuple[Any, ImageReport]], keep: list[int]) -> float:
    """The one judge's value of the accepted views of the reports ``keep``."""
    patch, ratings = [], []
    for k in keep:
        for p in images[k][1].patches:
            if p.accepted:
                patch.append(p.patch)
                ratings.append([p.ratings_deg[n] for n in inst.rating_names])
    state = build_mission_state(inst.n_ratings, site=inst.start_site, views_patch=patch,
                                views_ratings_deg=np.asarray(ratings, dtype=float).reshape(
                                    -1, inst.n_ratings))
    return score_route(inst, [], state).total


def data_audit(inst: Instance, images: Sequence[tuple[Any, ImageReport]],
               faults: Sequence[ResolvedFault]) -> dict | None:
    """The data figures of a run (``None`` without a data budget); see the module docstring.

    Returns
    -------
    dict
        ``storage_B``, ``peak_storage_B`` (as flown), ``overflowed`` (peak over storage),
        ``images_stored``, ``images_discarded_storage_full``, ``images_arrived`` and
        ``images_arrived_as_planned``, ``value_taken`` (every stored image's views),
        ``value_arrived``, ``value_arrived_as_planned``, ``value_lost_to_downlink``,
        ``capacity_lost_B`` (what the faults took from the windows) and ``arrive_s`` (for
        each index into ``images`` of a report that arrived as flown, when; not JSON: the
        caller takes it out).
    """
    if not inst.has_data_budget:
        return None
    planned, flown = link_of(inst), flown_link(inst, faults)
    image, stored_s, which = stored_images(inst, images)
    arrive_flown, peak = replay(inst, flown, image, stored_s)
    arrive_planned, _ = replay(inst, planned, image, stored_s)
    got = [which[j] for j in np.flatnonzero(np.isfinite(arrive_flown))]
    got_planned = [which[j] for j in np.flatnonzero(np.isfinite(arrive_planned))]
    value_arrived = _value(inst, images, got)
    value_planned = _value(inst, images, got_planned)
    discarded = sum(1 for _r, rep in images
                    if rep.patches and all(p.reason == "storage_full" for p in rep.patches))
    return {"storage_B": float(inst.storage_B), "peak_storage_B": peak,
            "overflowed": bool(peak > float(inst.storage_B) + BYTES_TOLERANCE),
            "images_stored": int(image.size), "images_discarded_storage_full": discarded,
            "images_arrived": len(got), "images_arrived_as_planned": len(got_planned),
            "value_taken": _value(inst, images, which), "value_arrived": value_arrived,
            "value_arrived_as_planned": value_planned,
            "value_lost_to_downlink": max(value_planned - value_arrived, 0.0),
            "capacity_lost_B": max(planned.total_B - flown.total_B, 0.0),
            "arrive_s": {which[j]: float(arrive_flown[j])
                         for j in np.flatnonzero(np.isfinite(arrive_flown))}}
