"""Many gains and losses of the model objective at once: the searches' hot path.

A search asks the gain of every candidate node, and the loss of every visit, again and again;
one node at a time (:meth:`planner.recon.scorer.ModelScorer.gain`, the general rule of
:mod:`planner.recon.models`) is a few milliseconds of numpy each. Here, in one vectorised pass:

- :func:`fast_gains`: a node whose images touch no model but the main one: those of them that
  join it, one at a time (each with ``join_inliers`` matches to the main model and the node's
  images joined before it), gain the new pairs' rates on its patches, provided the rest of
  them could not join it even all together (their matches to it sum below the limit); the
  rest make models of their own, valued exactly by :func:`gains_alone`. A node touching one
  other model and none of the main one's images leaves the main model as it is when what it
  could make with that model is worth less. The others go to the general rule;
- :func:`fast_losses`: a visit whose images are all in the main model, and whose removal leaves
  the rest one group (grown one image at a time from the first, a compiled search through
  the stored edges), loses its pairs' rates; the others go to the general rule.

Both return what the general rule returns, to rounding (the tests hold them to it).
"""

from __future__ import annotations

import weakref
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any

import numpy as np

from planner.recon.arrays import distinct, union
from planner.recon.graph import join_groups
from planner.recon.kernels import grow_one_group
from planner.recon.pairs import (
    edges_of,
    entries_of_images,
    pair_rates,
    support_probability,
)
from planner.recon.table import ViewTable, node_inner_pairs

if TYPE_CHECKING:
    from planner.recon.scorer import ModelScorer


def fast_losses(sc: ModelScorer, nodes: Iterable[int]) -> np.ndarray:
    """:meth:`loss` of each of ``nodes``, (len,) float (to rounding), in one pass where a
    node's images are all in the main model and the rest of it stays connected."""
    arr = np.asarray(nodes if isinstance(nodes, np.ndarray) else list(nodes),
                     dtype=np.int64).reshape(-1)
    out = np.zeros(arr.size)
    main = sc.g.models.get(sc.g.main)
    if arr.size == 0 or main is None:
        return out
    t = sc.table
    ptr = sc.instance.node_image_ptr
    visited = sc._visited[arr]
    lo, hi = ptr[arr], ptr[arr + 1]
    imgs = entries_of_images_range(lo, hi)
    owner = np.repeat(np.arange(arr.size), hi - lo)
    fixed = np.isin(imgs, np.fromiter(sc.g.fixed, dtype=np.int64)) if sc.g.fixed else \
        np.zeros(imgs.size, dtype=bool)
    in_main = (sc.g.comp[imgs] == sc.g.main) & ~fixed
    n_in = np.bincount(owner, weights=in_main, minlength=arr.size)
    n_counted = np.bincount(owner, weights=(sc.g.comp[imgs] >= 0) & ~fixed,
                            minlength=arr.size)
    # none of its images in the main model: the main model keeps its value (0); some in
    # it, some in another model: the general rule
    fast = visited & (n_in > 0) & (n_in == n_counted)
    slow = visited & (n_in > 0) & ~fast
    # the rest of the main model must stay one group
    members, a_ptr, a_nbr, a_w = sc.g.model_csr(main)
    for x in np.flatnonzero(fast).tolist():
        removed = np.zeros(members.size, dtype=np.bool_)
        removed[np.searchsorted(members, imgs[owner == x])] = True
        if not grow_one_group(a_ptr, a_nbr, a_w, removed, sc.g.join):
            fast[x] = False
            slow[x] = True
    if fast.any():
        f_imgs = imgs[fast[owner]]
        f_owner = owner[fast[owner]]
        _, _, _, ents, rate = sc.g.scan(f_imgs, sc.g.main)
        own = np.full(t.n_images, -1, dtype=np.int64)
        own[f_imgs] = f_owner
        e_owner = own[t.entry_image[ents]]
        p_count = t.n_patches
        key = e_owner * p_count + t.entry_patch[ents]
        keys, inv = np.unique(key, return_inverse=True)
        removed_rate = np.bincount(inv, weights=rate, minlength=keys.size)
        lost_shown = np.bincount(inv, minlength=keys.size)
        # pairs among a node's own images were met from both sides: add one back
        iptr, inner_a, inner_b = node_inner_pairs(t)
        nodes_f = arr[distinct(f_owner)]
        sel = entries_of_images_range(iptr[nodes_f], iptr[nodes_f + 1])
        ia, ib = inner_a[sel], inner_b[sel]
        both = (own[t.entry_image[ia]] >= 0) & (own[t.entry_image[ib]] >= 0)
        ia, ib = ia[both], ib[both]
        if ia.size:
            back = pair_rates(t, sc.g.quality, ia, ib, sc.params.dense)
            np.add.at(removed_rate, np.searchsorted(keys, own[t.entry_image[ia]] * p_count
                                                    + t.entry_patch[ia]), -back)
        k = keys % p_count
        rate_new = np.maximum(main.rate[k] - removed_rate, 0.0)
        shown_new = main.shown[k] - lost_shown
        eps = sc.params.objective.first_view_weight
        ceil = sc.g.ceiling[k]
        d = t.patch_weight_m2[k] * (
            support_probability(rate_new, sc.params.dense, ceil)
            - support_probability(main.rate[k], sc.params.dense, ceil)
            + eps * ((shown_new > 0).astype(float) - (main.shown[k] > 0)))
        delta = np.bincount(keys // p_count, weights=d, minlength=arr.size)
        others = max((m.value for c, m in sc.g.models.items() if c != sc.g.main),
                     default=0.0)
        out[fast] = sc.gross_total - np.maximum(main.value + delta[fast], others)
    if sc._image_cost:  # a node removed saves its images' cost
        for x in np.flatnonzero(visited & ~slow).tolist():
            imgs = sc.images_of(int(arr[x]))
            out[x] -= sc._cost_of(imgs[sc.g.comp[imgs] >= 0])
    for x in np.flatnonzero(slow).tolist():
        out[x] = sc.loss(int(arr[x]))
    return out


def fast_gains(sc: ModelScorer, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gains of the nodes the module docstring's fast rule answers, in one pass; and a mask
    of the others, for :meth:`gain`."""
    t = sc.table
    m = nodes.size
    out = np.zeros(m, dtype=float)
    slow = np.zeros(m, dtype=bool)
    is_open = ~(sc._visited[nodes] | sc._excluded_mask[nodes])
    main = sc.g.models.get(sc.g.main)
    ptr = sc.instance.node_image_ptr
    cand = np.flatnonzero(is_open)
    if cand.size == 0:
        return out, slow
    if main is None:
        return gains_alone(sc, nodes, cand)
    imgs = entries_of_images_range(ptr[nodes[cand]], ptr[nodes[cand] + 1])
    owner = np.repeat(cand, ptr[nodes[cand] + 1] - ptr[nodes[cand]])
    fresh = sc.g.comp[imgs] < 0
    imgs, owner = imgs[fresh], owner[fresh]
    if imgs.size == 0:
        return out, slow
    owner_of_img = np.full(t.n_images, -1, dtype=np.int64)
    owner_of_img[imgs] = owner
    new_e, old_e, new_w, ents, rate_main = sc.g.scan(imgs, sc.g.main)
    # pairs among each node's own images
    iptr, inner_a, inner_b = node_inner_pairs(t)
    sel = entries_of_images_range(iptr[nodes[cand]], iptr[nodes[cand] + 1])
    ia, ib = inner_a[sel], inner_b[sel]
    fresh_pair = (sc.g.comp[t.entry_image[ia]] < 0) & (sc.g.comp[t.entry_image[ib]] < 0)
    ia, ib = ia[fresh_pair], ib[fresh_pair]
    ja, jb, jw = node_edges(sc, nodes[cand], sc.g.comp < 0)
    other = sc.g.comp[old_e] != sc.g.main
    limit = sc.g.join
    # each image's matches with the main model and the node's images joined to it before:
    # it joins when they reach the limit, and then adds its own to its node's other images
    acc = np.bincount(new_e[~other], weights=new_w[~other], minlength=t.n_images)
    linked = acc >= limit
    spread = np.zeros(t.n_images, dtype=bool)
    while ja.size:
        front = linked & ~spread
        step_a, step_b = front[ja] & ~linked[jb], front[jb] & ~linked[ja]
        if not (step_a.any() or step_b.any()):
            break
        spread |= front
        np.add.at(acc, jb[step_a], jw[step_a])
        np.add.at(acc, ja[step_b], jw[step_b])
        linked |= acc >= limit
    # the node's images left out could still join all together: the general rule decides
    loose_sum = np.bincount(owner[~linked[imgs]], weights=acc[imgs[~linked[imgs]]], minlength=m)
    near_main = np.zeros(m, dtype=bool)
    near_main[owner[acc[imgs] > 0]] = True
    # what a node's images outside the main model could be worth at most: the models
    # they touch plus every patch they show, certain and shown; below the main model's
    # value they change nothing, else (or when they merge another model into the main
    # one) the general rule decides
    other_best = np.zeros(m)
    np.maximum.at(other_best, owner_of_img[new_e[other]],
                  np.array([sc.g.models[int(c)].value for c in sc.g.comp[old_e[other]]]))
    touches_other = np.zeros(m, dtype=bool)
    touches_other[owner_of_img[new_e[other]]] = True
    # models touched per node: two of them may join through the node and then the main one
    n_labels = int(sc.g.comp.max(initial=0)) + 1
    pair_key = distinct(owner_of_img[new_e[other]] * n_labels + sc.g.comp[old_e[other]])
    n_touched = np.bincount(pair_key // n_labels, minlength=m)
    loose = ~linked[t.entry_image[ents]]
    reach = np.bincount(owner_of_img[t.entry_image[ents[loose]]],
                        weights=t.patch_weight_m2[t.entry_patch[ents[loose]]], minlength=m)
    cap = sc.params.objective.first_view_weight + sc.params.dense.max_coverage
    # the images not joined to the main model, where they touch no other model, make
    # models of their own: the best of them exactly
    plain = is_open & ~touches_other
    loose_img = np.zeros(t.n_images, dtype=bool)
    loose_img[imgs[~linked[imgs]]] = True
    own, own_slow = gains_alone(sc, nodes, np.flatnonzero(plain), loose_img)
    slow[plain] = own_slow[plain]
    slow |= (touches_other & (near_main | (n_touched > 1)
                              | (other_best + cap * reach >= main.value)))
    slow |= loose_sum >= limit
    slow &= is_open
    ok_ent = ~slow[owner_of_img[t.entry_image[ents]]] & linked[t.entry_image[ents]]
    ok_in = (~slow[owner_of_img[t.entry_image[ia]]] & linked[t.entry_image[ia]]
             & linked[t.entry_image[ib]])
    pa = np.r_[ents[ok_ent], ia[ok_in]]
    rates = np.r_[rate_main[ok_ent],
                  pair_rates(t, sc.g.quality, ia[ok_in], ib[ok_in], sc.params.dense)]
    p_count = t.n_patches
    key_rate = owner_of_img[t.entry_image[pa]] * p_count + t.entry_patch[pa]
    key_shown = (owner_of_img[t.entry_image[ents[ok_ent]]] * p_count
                 + t.entry_patch[ents[ok_ent]])
    keys = union(key_rate, key_shown)
    if keys.size:
        add_rate = np.zeros(keys.size)
        np.add.at(add_rate, np.searchsorted(keys, key_rate), rates)
        k = keys % p_count
        ceil = sc.g.ceiling[k]
        prob_new = support_probability(main.rate[k] + add_rate, sc.params.dense, ceil)
        prob_old = support_probability(main.rate[k], sc.params.dense, ceil)
        eps = sc.params.objective.first_view_weight
        first = (main.shown[k] == 0).astype(float)  # each key's patch: shown by its node
        np.add.at(out, keys // p_count,
                  t.patch_weight_m2[k] * (prob_new - prob_old + eps * first))
    # the main model grown by the node, or the best model its other images make
    store = is_open & ~slow & ~touches_other
    sc._cached_at[nodes[store]] = sc.g.version
    sc._cached_delta[nodes[store]] = out[store]
    sc._cached_own[nodes[store]] = own[store]
    out = np.maximum(main.value + out, own) - main.value
    out[slow | ~is_open] = 0.0
    return out, slow


def node_edges(sc: ModelScorer, nodes: np.ndarray, keep: np.ndarray | None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The weighted edges among each of ``nodes``' own images (both images with ``keep``),
    from the instance's list of them (:func:`inner_edges`): an edge depends on its two images
    alone."""
    ptr, a, b, w = inner_edges(sc.table, sc.params.match)
    sel = entries_of_images_range(ptr[nodes], ptr[nodes + 1])
    a, b, w = a[sel], b[sel], w[sel]
    if keep is not None:
        ok = keep[a] & keep[b]
        a, b, w = a[ok], b[ok], w[ok]
    return a, b, w


def gains_alone(sc: ModelScorer, nodes: np.ndarray, cand: np.ndarray,
                        keep: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The best model each node's images make alone (the pieces their own edges join),
    in one pass: the gains with nothing counted; and a mask of the nodes left to
    :meth:`gain` (none). ``keep`` (I,) bool: only those images of the nodes count."""
    t = sc.table
    m = nodes.size
    out = np.zeros(m, dtype=float)
    slow = np.zeros(m, dtype=bool)
    ptr = sc.instance.node_image_ptr
    lo, hi = ptr[nodes[cand]], ptr[nodes[cand] + 1]
    imgs = entries_of_images_range(lo, hi)
    owner = np.repeat(cand, hi - lo)
    iptr, inner_a, inner_b = node_inner_pairs(t)
    sel = entries_of_images_range(iptr[nodes[cand]], iptr[nodes[cand] + 1])
    ia, ib = inner_a[sel], inner_b[sel]
    if keep is not None:
        owner, imgs = owner[keep[imgs]], imgs[keep[imgs]]
        both = keep[t.entry_image[ia]] & keep[t.entry_image[ib]]
        ia, ib = ia[both], ib[both]
    ja, jb, jw = node_edges(sc, nodes[cand], keep)
    owner_of_img = np.full(t.n_images, -1, dtype=np.int64)
    owner_of_img[imgs] = owner
    # each image's group: what its node's images make alone under their weighted edges
    group = np.full(t.n_images, -1, dtype=np.int64)
    group[imgs] = imgs  # no edge: every image alone
    if ja.size:  # the edges join images of one node only: the groups of them all at once
        local = np.full(t.n_images, -1, dtype=np.int64)
        local[imgs] = np.arange(imgs.size)
        lab = join_groups(imgs.size, local[ja], local[jb], jw, sc.g.join)
        group[imgs] = imgs[lab]
    ents = entries_of_images(t, imgs)
    eps = sc.params.objective.first_view_weight
    g_ent = group[t.entry_image[ents]]
    keys = distinct(g_ent * t.n_patches + t.entry_patch[ents])
    same = group[t.entry_image[ia]] == group[t.entry_image[ib]]
    rates = pair_rates(t, sc.g.quality, ia[same], ib[same], sc.params.dense)
    r = np.zeros(keys.size)
    np.add.at(r, np.searchsorted(keys, group[t.entry_image[ia[same]]] * t.n_patches
                                 + t.entry_patch[ia[same]]), rates)
    k = keys % t.n_patches
    val = t.patch_weight_m2[k] * (support_probability(r, sc.params.dense, sc.g.ceiling[k]) + eps)
    g_of_key = keys // t.n_patches
    ug, inv = np.unique(g_of_key, return_inverse=True)
    g_val = np.bincount(inv, weights=val, minlength=ug.size)
    np.maximum.at(out, owner_of_img[ug], g_val)
    return out, slow


_INNER_EDGES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def inner_edges(table: ViewTable, match: Any
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every weighted edge of the view graph between two images of one node, grouped by node
    (cached per table and match parameters): ``ptr`` (N + 1,), image ``a``, image ``b``,
    expected inliers ``w``."""
    per = _INNER_EDGES.setdefault(table, {})
    got = per.get(match)
    if got is None:
        iptr, ia, ib = node_inner_pairs(table)
        a, b, mu = edges_of(table, ia, ib, match)
        node = table.image_node[a]
        order = np.argsort(node, kind="stable")
        a, b, mu = a[order], b[order], mu[order]
        n_nodes = int(table.image_node.max(initial=-1)) + 1
        ptr = np.searchsorted(node[order], np.arange(n_nodes + 1)).astype(np.int64)
        got = per[match] = (ptr, a, b, mu)
    return got


def entries_of_images_range(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Concatenated ``arange(lo[i], hi[i])``."""
    counts = np.asarray(hi, dtype=np.int64) - np.asarray(lo, dtype=np.int64)
    return (np.repeat(np.asarray(lo, dtype=np.int64) - np.cumsum(counts) + counts, counts)
            + np.arange(int(counts.sum())))
