"""The counted images' models: the view graph's joined groups as images come and go.

:class:`ModelGraph` is what :class:`planner.recon.scorer.ModelScorer` keeps, none of it
quadratic in the instance:

- per patch, the footprint entries of the counted images that hold it (a short list each);
- per counted image, its model and its matching neighbours with their expected inliers (the
  view graph's weighted edges among counted images); per model, its summed inliers with
  every other model (``links``, each below the join limit);
- per model (:class:`Model`), its members, each patch's rate ``lambda`` and how many members
  show it, and its value (:func:`planner.recon.predict.component_value`'s).

Adding images finds their entry pairs with the counted entries of the same patches (the
compiled scan of :mod:`planner.recon.kernels`), hence their weighted edges; the new images
and the models, as single vertices with their summed links, are joined by
:func:`planner.recon.graph.join_groups` (a model can join through another one the new images
linked it to); a group with one model gains the new pairs' rates only, one with several gets
the smaller ones' rates and their cross pairs added to the largest's. Removing images takes
their pairs off their model when the rest still makes one group, and recomputes each piece
when it falls apart (the pieces cannot join another model: their links only fell). Every
change stamps the patches it touched (``patch_version``), or the whole graph when the main
model is another one (``main_version``), so that values cached elsewhere know when they are
stale.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.problem import Instance
from planner.recon.arrays import distinct
from planner.recon.graph import join_groups
from planner.recon.kernels import grow_one_group, scan_new_images
from planner.recon.pairs import (
    angle_window,
    edges_of,
    entries_of_images,
    entry_pairs,
    pair_rates,
    support_probability,
)
from planner.recon.params import MIN_INCIDENCE_COSINE, MIN_VIEW_COSINE, ReconParams
from planner.recon.table import ViewTable, entry_quality, patch_ceiling, view_table


@dataclass
class Model:
    """One model: a joined group of counted images."""

    members: set[int]
    rate: np.ndarray  # (P,) float
    shown: np.ndarray  # (P,) int64, members holding the patch
    value: float
    # its weighted edges among its members as CSR (sorted members, ptr, nbr, weight), built
    # on first use: a model's members and their edges to each other never change (a change
    # makes a new Model)
    csr: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None

    def key(self) -> tuple[float, int, int]:
        """The main model is the one of the largest key."""
        return (self.value, len(self.members), -min(self.members))

    def copy(self) -> Model:
        return Model(set(self.members), self.rate.copy(), self.shown.copy(), self.value,
                     self.csr)


@dataclass
class Group:
    """What a set of new images makes with the models it touches: one future model."""

    images: list[int]
    absorbed: list[int]  # labels of the models it merges
    rate: np.ndarray
    shown: np.ndarray
    value: float
    changed: np.ndarray | None = None  # patches whose rate or shown changed (None: all)


class ModelGraph:
    """The models of a set of counted images (see the module docstring).

    Parameters
    ----------
    instance : Instance
        With view geometry.
    params : ReconParams
    fixed : (A,) int
        Images counted from the start that are never removed (a mission state's).
    """

    def __init__(self, instance: Instance, params: ReconParams,
                 fixed: np.ndarray | None = None) -> None:
        self.instance = instance
        self.params = params
        self.table: ViewTable = view_table(instance)
        self.quality = entry_quality(self.table, params.dense)
        self.ceiling = patch_ceiling(self.table, params.dense)  # (P,) the foot of the wall's cap
        t = self.table
        self.comp = np.full(t.n_images, -1, dtype=np.int64)
        self.models: dict[int, Model] = {}
        self.adj: dict[int, dict[int, float]] = {}
        self.links: dict[int, dict[int, float]] = {}
        self.next_label = 0
        per_patch = np.bincount(t.entry_patch, minlength=t.n_patches)
        self.cap = max(4, int(min(per_patch.max(initial=0), 16)))
        self.plist = np.full((t.n_patches, self.cap), -1, dtype=np.int64)
        self.pcnt = np.zeros(t.n_patches, dtype=np.int64)
        self.ppos = np.full(t.entry_patch.size, -1, dtype=np.int64)
        self.main: int = -1
        # change stamps: the version of each patch's last change, and of the last change of
        # the main model as a whole
        self.version = 0
        self.patch_version = np.zeros(t.n_patches, dtype=np.int64)
        self.main_version = 0
        mp, dp = params.match, params.dense
        self.match_args = np.array([mp.intercept, mp.overlap_weight, mp.min_overlap,
                                    mp.view_angle_scale_deg, mp.range_ratio_scale,
                                    mp.sun_azimuth_scale_deg, mp.sun_elevation_scale_deg,
                                    mp.tilt_scale, mp.incidence_weight,
                                    MIN_INCIDENCE_COSINE, MIN_VIEW_COSINE,
                                    mp.min_pair_inliers, mp.grazing_weight], dtype=float)
        self.join = float(mp.join_inliers)
        cos_lo, cos_hi = angle_window(dp)
        self.dense_args = np.array([dp.pair_rate, cos_lo, cos_hi, dp.sun_azimuth_scale_deg,
                                    dp.sun_elevation_scale_deg], dtype=float)
        taken = (np.zeros(0, dtype=np.int64) if fixed is None
                 else distinct(np.asarray(fixed, dtype=np.int64)))
        if taken.size and (taken[0] < 0 or taken[-1] >= t.n_images):
            raise ValueError(f"MissionState.images_taken holds an image outside "
                             f"0..{t.n_images - 1}")
        self.fixed = frozenset(int(i) for i in taken)
        if taken.size:
            self.commit(self.plan_add(taken), taken)

    @property
    def value(self) -> float:
        """The main model's value (0 with no model)."""
        return self.models[self.main].value if self.main >= 0 else 0.0

    @property
    def main_model(self) -> Model | None:
        return self.models.get(self.main)

    def copy(self) -> ModelGraph:
        """An independent graph of the same images."""
        other = object.__new__(ModelGraph)
        other.__dict__.update(self.__dict__)
        for name in ("comp", "plist", "pcnt", "ppos", "patch_version"):
            setattr(other, name, getattr(self, name).copy())
        other.models = {k: m.copy() for k, m in self.models.items()}
        other.adj = {k: dict(v) for k, v in self.adj.items()}
        other.links = {k: dict(v) for k, v in self.links.items()}
        return other

    @property
    def counted_images(self) -> np.ndarray:
        """The counted images (the state's and the nodes'), ascending."""
        return np.flatnonzero(self.comp >= 0)

    def touch(self, entries: np.ndarray) -> None:
        """The patches of ``entries`` changed: gains cached before are stale there."""
        self.version += 1
        self.patch_version[self.table.entry_patch[entries]] = self.version

    def touch_all(self) -> None:
        self.version += 1
        self.main_version = self.version

    def adjacency_csr(self, members: np.ndarray, local: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The weighted view graph among ``members`` as CSR over their local indices:
        ``ptr``, ``nbr``, ``weight``."""
        nbrs, ws = [], []
        for i in members.tolist():
            d = self.adj.get(int(i), {})
            nbrs.append(np.array([local[v] for v in d if local[v] >= 0], dtype=np.int64))
            ws.append(np.array([x for v, x in d.items() if local[v] >= 0], dtype=float))
        ptr = np.r_[0, np.cumsum([x.size for x in nbrs])].astype(np.int64)
        nbr = np.concatenate(nbrs) if nbrs else np.zeros(0, dtype=np.int64)
        wt = np.concatenate(ws) if ws else np.zeros(0)
        return ptr, nbr.astype(np.int64), wt.astype(float)

    def model_csr(self, model: Model) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``model``'s weighted edges among its members: (sorted members, ptr, nbr, weight)
        over the members' local indices, kept on the model."""
        if model.csr is None:
            members = np.array(sorted(model.members), dtype=np.int64)
            local = np.full(self.table.n_images, -1, dtype=np.int64)
            local[members] = np.arange(members.size)
            model.csr = (members, *self.adjacency_csr(members, local))
        return model.csr

    def still_one(self, model: Model, lost: np.ndarray) -> bool:
        """Whether ``model`` without the images ``lost`` certainly stays one group
        (:func:`planner.recon.kernels.grow_one_group`'s test)."""
        members, ptr, nbr, w = self.model_csr(model)
        removed = np.zeros(members.size, dtype=np.bool_)
        removed[np.searchsorted(members, lost)] = True
        return bool(grow_one_group(ptr, nbr, w, removed, self.join))

    def relink_group(self, label: int, absorbed: list[int], new_images: list[int]) -> None:
        """``links`` after model ``label`` was made of the models ``absorbed`` and the images
        ``new_images`` (their edges already stored): the absorbed models' links summed, plus
        the new images' edges to other models."""
        row: dict[int, float] = {}
        gone = set(absorbed)
        for c in absorbed:
            for d, x in self.links.pop(c, {}).items():
                if d not in gone:
                    row[d] = row.get(d, 0.0) + x
        for d in list(row):
            for c in absorbed:
                self.links.get(d, {}).pop(c, None)
        for i in new_images:
            for y, x in self.adj.get(i, {}).items():
                cy = int(self.comp[y])
                if cy >= 0 and cy != label:
                    row[cy] = row.get(cy, 0.0) + x
        if row:
            self.links[label] = row
            for d, x in row.items():
                self.links.setdefault(d, {})[label] = x

    def relink(self) -> None:
        """``links`` from the stored edges: each two models' summed expected inliers."""
        links: dict[int, dict[int, float]] = {}
        comp = self.comp
        for x, d in self.adj.items():
            cx = int(comp[x])
            for y, w in d.items():
                cy = int(comp[y])
                if x < y and cx != cy and cx >= 0 and cy >= 0:
                    row = links.setdefault(cx, {})
                    row[cy] = row.get(cy, 0.0) + w
                    col = links.setdefault(cy, {})
                    col[cx] = col.get(cx, 0.0) + w
        self.links = links

    def join_within(self, images: list[int]) -> list[list[int]]:
        """The groups ``images`` make on their own (the stored edges among them), each
        sorted, in order of their smallest image."""
        local = {v: k for k, v in enumerate(images)}
        a, b, w = [], [], []
        for x in images:
            for y, z in self.adj.get(x, {}).items():
                if x < y and y in local:
                    a.append(local[x])
                    b.append(local[y])
                    w.append(z)
        lab = join_groups(len(images), np.array(a, dtype=np.int64), np.array(b, dtype=np.int64),
                          np.array(w, dtype=float), self.join)
        groups: dict[int, list[int]] = {}
        for k, g in enumerate(lab.tolist()):
            groups.setdefault(g, []).append(images[k])
        return [sorted(v) for _, v in sorted(groups.items(), key=lambda kv: min(kv[1]))]

    # ----- updates ---------------------------------------------------------------------

    def counted_partners(self, entries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every (new entry, counted entry) on one patch: (M,), (M,) entry ids."""
        t = self.table
        k = t.entry_patch[entries]
        cnt = self.pcnt[k]
        total = int(cnt.sum())
        if total == 0:
            empty = np.zeros(0, dtype=np.int64)
            return empty, empty
        new = np.repeat(entries, cnt)
        off = np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        old = self.plist[np.repeat(k, cnt), off]
        return new, old

    def scan(self, imgs: np.ndarray, target: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Weighted edges of the uncounted ``imgs`` to counted images (new, old, expected
        inliers), their entries, and each entry's rate with the counted images of model
        ``target`` (:func:`planner.recon.kernels.scan_new_images`)."""
        t = self.table
        ptr = t.foot_ptr
        counts = ptr[imgs + 1] - ptr[imgs]
        ents = entries_of_images(t, imgs)
        img_ptr = np.r_[0, np.cumsum(counts)].astype(np.int64)
        e_new, e_old, e_w, rate = scan_new_images(
            ents, img_ptr, imgs.astype(np.int64), self.plist, self.pcnt, t.entry_image,
            t.entry_patch, t.entry_ray, t.entry_log_range, t.entry_cos_view,
            t.entry_cos_incidence, t.entry_grazing, t.entry_area_m2, t.image_area_m2,
            t.image_sun_az_deg, t.image_sun_el_deg, self.comp, int(target), self.quality,
            self.match_args, self.dense_args)
        return e_new, e_old, e_w, ents, rate

    def insert_entries(self, entries: np.ndarray) -> None:
        t = self.table
        k = t.entry_patch[entries]
        need = int(np.bincount(k, minlength=t.n_patches).max(initial=0) + self.pcnt.max())
        if need > self.cap:
            cap = max(need, 2 * self.cap)
            grown = np.full((t.n_patches, cap), -1, dtype=np.int64)
            grown[:, :self.cap] = self.plist
            self.plist, self.cap = grown, cap
        order = np.argsort(k, kind="stable")
        ks, es = k[order], entries[order]
        first = np.r_[0, np.flatnonzero(np.diff(ks)) + 1]
        rank = np.arange(ks.size) - np.repeat(first, np.diff(np.r_[first, ks.size]))
        pos = self.pcnt[ks] + rank
        self.plist[ks, pos] = es
        self.ppos[es] = pos
        np.add.at(self.pcnt, ks, 1)

    def drop_entries(self, entries: np.ndarray) -> None:
        t = self.table
        for e in entries.tolist():
            k = int(t.entry_patch[e])
            pos = int(self.ppos[e])
            last = int(self.pcnt[k]) - 1
            moved = int(self.plist[k, last])
            self.plist[k, pos] = moved
            self.ppos[moved] = pos
            self.plist[k, last] = -1
            self.ppos[e] = -1
            self.pcnt[k] = last

    # ----- the general rule --------------------------------------------------------------
    def edges(self, ea: np.ndarray, eb: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The weighted edges (image a, image b, expected inliers) among entry pairs."""
        if ea.size == 0:
            empty = np.zeros(0, dtype=np.int64)
            return empty, empty, np.zeros(0)
        return edges_of(self.table, ea, eb, self.params.match)

    def rates(self, ea: np.ndarray, eb: np.ndarray) -> np.ndarray:
        """(P,) the rates the entry pairs add."""
        t = self.table
        if ea.size == 0:
            return np.zeros(t.n_patches)
        return np.bincount(t.entry_patch[ea], weights=pair_rates(t, self.quality, ea, eb,
                                                                 self.params.dense),
                           minlength=t.n_patches)

    def shown(self, images: np.ndarray) -> np.ndarray:
        t = self.table
        ents = entries_of_images(t, images)
        return np.bincount(t.entry_patch[ents], minlength=t.n_patches).astype(np.int64)

    def value_of(self, rate: np.ndarray, shown: np.ndarray) -> float:
        w = self.table.patch_weight_m2
        prob = support_probability(rate, self.params.dense, self.ceiling)
        return float(np.sum(w * (prob + self.params.objective.first_view_weight * (shown > 0))))

    def scratch(self, images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rates and shown counts of a model of ``images``, from nothing."""
        ents = entries_of_images(self.table, images)
        ea, eb = entry_pairs(self.table, ents)
        return self.rates(ea, eb), self.shown(images)

    def plan_add(self, imgs: np.ndarray
                 ) -> tuple[list[Group], tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """The models the uncounted images ``imgs`` would make with the counted ones, and the
        weighted edges they would add (image a, image b, expected inliers)."""
        t = self.table
        new_e, old_e, new_w, ents, rate_main = self.scan(imgs, self.main)
        ia, ib = entry_pairs(t, ents)  # among the new images themselves
        ja, jb, jw = self.edges(ia, ib)
        n_new = imgs.size
        local = np.full(t.n_images, -1, dtype=np.int64)
        local[imgs] = np.arange(n_new)
        # every model is one vertex after the new images', with its links to the others
        touched = np.array(sorted(self.models), dtype=np.int64)
        tok = n_new + np.searchsorted(touched, self.comp[old_e])
        la, lb, lw = [], [], []
        for c, row in self.links.items():
            for d, x in row.items():
                if c < d:
                    la.append(c)
                    lb.append(d)
                    lw.append(x)
        la_ = n_new + np.searchsorted(touched, np.array(la, dtype=np.int64))
        lb_ = n_new + np.searchsorted(touched, np.array(lb, dtype=np.int64))
        lab = join_groups(n_new + touched.size, np.r_[local[new_e], local[ja], la_],
                          np.r_[tok, local[jb], lb_], np.r_[new_w, jw, np.array(lw, float)],
                          self.join)
        ent_lab = lab[local[t.entry_image[ents]]]
        inner_lab = lab[local[t.entry_image[ia]]]
        inner_ok = inner_lab == lab[local[t.entry_image[ib]]]
        touched_lab = lab[n_new:]
        groups: list[Group] = []
        for g in distinct(lab[:n_new]).tolist():
            g_imgs = imgs[lab[:n_new] == g]
            absorbed = touched[touched_lab == g].tolist()
            inner = inner_ok & (inner_lab == g)
            if not absorbed:
                rate = self.rates(ia[inner], ib[inner])
                shown = self.shown(g_imgs)
                groups.append(Group(g_imgs.tolist(), [], rate, shown, self.value_of(rate, shown)))
                continue
            base_label = max(absorbed, key=lambda c: len(self.models[c].members))
            base = self.models[base_label]
            pa, pb = [ia[inner]], [ib[inner]]
            add_shown = self.shown(g_imgs)
            add_rate_parts = []
            mine = ent_lab == g
            if len(absorbed) == 1 and base_label == self.main:
                add_rate_parts.append(np.bincount(t.entry_patch[ents[mine]],
                                                  weights=rate_main[mine],
                                                  minlength=t.n_patches))
            else:  # pairs with every absorbed model, found again
                na, nb = self.counted_partners(ents[mine])
                sel = np.isin(self.comp[t.entry_image[nb]], absorbed)
                pa.append(na[sel])
                pb.append(nb[sel])
            if len(absorbed) > 1:  # the smaller models' own rates and their cross pairs
                small = [c for c in absorbed if c != base_label]
                s_imgs = np.fromiter((i for c in small for i in self.models[c].members),
                                     dtype=np.int64)
                s_ents = entries_of_images(t, s_imgs)
                xa, xb = self.counted_partners(s_ents)
                ca, cb = self.comp[t.entry_image[xa]], self.comp[t.entry_image[xb]]
                keep = (ca != cb) & np.isin(cb, absorbed)
                # two smaller models' pairs are met from both sides: keep one
                keep &= (cb == base_label) | (t.entry_image[xa] < t.entry_image[xb])
                pa.append(xa[keep])
                pb.append(xb[keep])
                for c in small:
                    add_rate_parts.append(self.models[c].rate)
                    add_shown = add_shown + self.models[c].shown
            add_rate = self.rates(np.concatenate(pa), np.concatenate(pb))
            for part in add_rate_parts:
                add_rate = add_rate + part
            rate = base.rate + add_rate
            shown = base.shown + add_shown
            changed = np.flatnonzero((add_rate != 0) | (add_shown != 0))
            w = t.patch_weight_m2[changed]
            eps = self.params.objective.first_view_weight
            ceil = self.ceiling[changed]
            prob_new = support_probability(rate[changed], self.params.dense, ceil)
            prob_old = support_probability(base.rate[changed], self.params.dense, ceil)
            delta = float(np.sum(w * (prob_new - prob_old
                                      + eps * ((shown[changed] > 0).astype(float)
                                               - (base.shown[changed] > 0)))))
            groups.append(Group(g_imgs.tolist(), absorbed, rate, shown, base.value + delta,
                                 changed))
        return groups, (np.r_[new_e, ja], np.r_[old_e, jb], np.r_[new_w, jw])

    def value_after(self, groups: list[Group]) -> float:
        absorbed = {c for g in groups for c in g.absorbed}
        best = max((m.value for c, m in self.models.items() if c not in absorbed), default=0.0)
        return max([best, *(g.value for g in groups)])

    def commit(self, planned: tuple[list[Group], tuple[np.ndarray, np.ndarray, np.ndarray]],
                imgs: np.ndarray) -> None:
        """Apply :meth:`plan_add`'s outcome for the new images ``imgs``."""
        t = self.table
        groups, (ea_, eb_, ew_) = planned
        ents = entries_of_images(t, imgs)
        old_main = self.models.get(self.main)
        old_members = old_main.members if old_main is not None else set()
        changed = [ents]
        made: list[tuple[int, list[int], list[int]]] = []
        for a, b, w in zip(ea_.tolist(), eb_.tolist(), ew_.tolist(), strict=True):
            self.adj.setdefault(a, {})[b] = w
            self.adj.setdefault(b, {})[a] = w
        for g in groups:
            members = set(g.images)
            for c in g.absorbed:
                gone = self.models.pop(c).members
                if c != self.main and len(g.absorbed) > 1:
                    changed.append(entries_of_images(t, np.fromiter(gone, dtype=np.int64)))
                members |= gone
            label = self.next_label
            self.next_label += 1
            self.models[label] = Model(members, g.rate, g.shown, g.value)
            self.comp[np.fromiter(members, dtype=np.int64)] = label
            made.append((label, g.absorbed, g.images))
        for label, absorbed, new_images in made:
            self.relink_group(label, absorbed, new_images)
        self.insert_entries(ents)
        self.pick_main()
        self.touch(np.concatenate(changed))
        if not old_members <= self.models[self.main].members:
            self.touch_all()

    def pick_main(self) -> None:
        self.main = (max(self.models, key=lambda c: self.models[c].key())
                      if self.models else -1)

    def plan_remove(self, imgs: np.ndarray) -> dict[int, list[tuple[list[int], np.ndarray,
                                                                      np.ndarray, float]]]:
        """Per model that loses images: its pieces after the loss (members, rate, shown, value)."""
        t = self.table
        imgs = np.array([i for i in imgs.tolist() if self.comp[i] >= 0 and i not in self.fixed],
                        dtype=np.int64)
        out: dict[int, list[tuple[list[int], np.ndarray, np.ndarray, float]]] = {}
        gone = set(imgs.tolist())
        for c in sorted({int(self.comp[i]) for i in imgs.tolist()}):
            model = self.models[c]
            rest = [i for i in model.members if i not in gone]
            lost = np.array(sorted(model.members & gone), dtype=np.int64)
            if not rest:
                out[c] = []
                continue
            pieces = ([sorted(rest)] if self.still_one(model, lost)
                      else self.join_within(sorted(rest)))
            if len(pieces) == 1:
                ents = entries_of_images(t, lost)
                na, nb = self.counted_partners(ents)
                keep = (self.comp[t.entry_image[nb]] == c)
                # pairs inside the lost images are met twice (once from each side): keep one
                lost_b = np.isin(t.entry_image[nb], lost)
                keep &= ~lost_b | (t.entry_image[na] < t.entry_image[nb])
                rate = np.maximum(model.rate - self.rates(na[keep], nb[keep]), 0.0)
                shown = model.shown - self.shown(lost)
                out[c] = [(pieces[0], rate, shown, self.value_of(rate, shown))]
            else:
                got = []
                for piece in pieces:
                    rate, shown = self.scratch(np.array(piece, dtype=np.int64))
                    got.append((piece, rate, shown, self.value_of(rate, shown)))
                out[c] = got
        return out

    def value_after_remove(self, pieces: dict) -> float:
        best = max((m.value for c, m in self.models.items() if c not in pieces), default=0.0)
        vals = [v for got in pieces.values() for (_, _, _, v) in got]
        return max([best, *vals])

    def commit_remove(self, imgs: np.ndarray, pieces: dict) -> None:
        t = self.table
        imgs = np.array([i for i in imgs.tolist() if self.comp[i] >= 0 and i not in self.fixed],
                        dtype=np.int64)
        old_main = self.models.get(self.main)
        kept = (old_main.members - set(imgs.tolist())) if old_main is not None else set()
        for c, got in pieces.items():
            del self.models[c]
            for members, rate, shown, value in got:
                label = self.next_label
                self.next_label += 1
                self.models[label] = Model(set(members), rate, shown, value)
                self.comp[np.array(members, dtype=np.int64)] = label
        for i in imgs.tolist():
            for nb in self.adj.pop(i, {}):
                self.adj.get(nb, {}).pop(i, None)
        self.comp[imgs] = -1
        ents = entries_of_images(t, imgs)
        self.drop_entries(ents)
        self.relink()
        self.pick_main()
        self.touch(ents)
        new_main = self.models.get(self.main)
        if new_main is None or new_main.members != kept:
            self.touch_all()

    def rebuild(self, images: np.ndarray) -> None:
        """Every model from nothing, for the counted images ``images``."""
        t = self.table
        ents = entries_of_images(t, images)
        ea, eb = entry_pairs(t, ents)
        a, b, w = self.edges(ea, eb)
        self.adj = {}
        for x, y, z in zip(a.tolist(), b.tolist(), w.tolist(), strict=True):
            self.adj.setdefault(x, {})[y] = z
            self.adj.setdefault(y, {})[x] = z
        local = np.full(t.n_images, -1, dtype=np.int64)
        local[images] = np.arange(images.size)
        lab = join_groups(images.size, local[a], local[b], w, self.join)
        self.comp[:] = -1
        self.models = {}
        for g in distinct(lab).tolist():
            members = images[lab == g]
            rate, shown = self.scratch(members)
            label = self.next_label
            self.next_label += 1
            self.models[label] = Model(set(members.tolist()), rate, shown,
                                         self.value_of(rate, shown))
            self.comp[members] = label
        self.plist[:] = -1
        self.pcnt[:] = 0
        self.ppos[:] = -1
        self.insert_entries(ents)
        self.relink()
        self.pick_main()
        self.touch_all()
