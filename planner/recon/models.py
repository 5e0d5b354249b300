"""The counted images' models: the view graph's components as images come and go.

:class:`ModelGraph` is what :class:`planner.recon.scorer.ModelScorer` keeps, none of it
quadratic in the instance:

- per patch, the footprint entries of the counted images that hold it (a short list each);
- per counted image, its model (component) and its matching neighbours (the view graph's
  edges among counted images);
- per model (:class:`Model`), its members, each patch's rate ``lambda`` and how many members
  show it, and its value (:func:`planner.recon.predict.component_value`'s).

Adding images finds their entry pairs with the counted entries of the same patches (the
compiled scan of :mod:`planner.recon.kernels`), hence their edges; the models those edges
touch merge with them (one touched: its rates gain the new pairs only; several: the smaller
ones' rates and their cross pairs are added to the largest's). Removing images takes their
pairs off their model when the rest stays connected (a search through the stored edges), and
recomputes each piece when the rest falls apart. Every change stamps the patches it touched
(``patch_version``), or the whole graph when the main model is another one
(``main_version``), so that values cached elsewhere know when they are stale.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.problem import Instance
from planner.recon.arrays import distinct
from planner.recon.graph import components, connected_pieces
from planner.recon.kernels import scan_new_images
from planner.recon.pairs import (
    angle_window,
    edge_log_odds_limit,
    entries_of_images,
    entry_pairs,
    match_log_odds,
    pair_features,
    pair_rates,
    support_probability,
)
from planner.recon.params import ReconParams
from planner.recon.table import ViewTable, entry_quality, view_table


@dataclass
class Model:
    """One connected component of counted images."""

    members: set[int]
    rate: np.ndarray  # (P,) float
    shown: np.ndarray  # (P,) int64, members holding the patch
    value: float

    def key(self) -> tuple[float, int, int]:
        """The main model is the one of the largest key."""
        return (self.value, len(self.members), -min(self.members))

    def copy(self) -> Model:
        return Model(set(self.members), self.rate.copy(), self.shown.copy(), self.value)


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
        t = self.table
        self.comp = np.full(t.n_images, -1, dtype=np.int64)
        self.models: dict[int, Model] = {}
        self.adj: dict[int, set[int]] = {}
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
                                    edge_log_odds_limit(mp)], dtype=float)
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
        other.adj = {k: set(v) for k, v in self.adj.items()}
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
                       ) -> tuple[np.ndarray, np.ndarray]:
        """The view graph among ``members`` as CSR over their local indices."""
        nbrs = [np.array([local[v] for v in self.adj.get(int(i), ()) if local[v] >= 0],
                         dtype=np.int64) for i in members.tolist()]
        ptr = np.r_[0, np.cumsum([x.size for x in nbrs])].astype(np.int64)
        nbr = np.concatenate(nbrs) if nbrs else np.zeros(0, dtype=np.int64)
        return ptr, nbr.astype(np.int64)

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
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Edges of the uncounted ``imgs`` to counted images (new, old), their entries, and
        each entry's rate with the counted images of model ``target``
        (:func:`planner.recon.kernels.scan_new_images`)."""
        t = self.table
        ptr = t.foot_ptr
        counts = ptr[imgs + 1] - ptr[imgs]
        ents = entries_of_images(t, imgs)
        img_ptr = np.r_[0, np.cumsum(counts)].astype(np.int64)
        e_new, e_old, rate = scan_new_images(
            ents, img_ptr, imgs.astype(np.int64), self.plist, self.pcnt, t.entry_image,
            t.entry_patch, t.entry_ray, t.entry_log_range, t.entry_area_m2, t.image_area_m2,
            t.image_sun_az_deg, t.image_sun_el_deg, self.comp, int(target), self.quality,
            self.match_args, self.dense_args)
        return e_new, e_old, ents, rate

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
    def edges(self, ea: np.ndarray, eb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The image pairs among entry pairs that pass the match rule."""
        if ea.size == 0:
            empty = np.zeros(0, dtype=np.int64)
            return empty, empty
        a, b, f = pair_features(self.table, ea, eb)
        p = self.params.match
        z = match_log_odds(f["overlap"], f["view_angle_deg"], f["ln_range_ratio"],
                           f["sun_az_deg"], f["sun_el_deg"], p)
        ok = (z >= edge_log_odds_limit(p)) & (f["overlap"] >= p.min_overlap)
        return a[ok], b[ok]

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
        prob = support_probability(rate, self.params.dense)
        return float(np.sum(w * (prob + self.params.objective.first_view_weight * (shown > 0))))

    def scratch(self, images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rates and shown counts of a model of ``images``, from nothing."""
        ents = entries_of_images(self.table, images)
        ea, eb = entry_pairs(self.table, ents)
        return self.rates(ea, eb), self.shown(images)

    def plan_add(self, imgs: np.ndarray) -> tuple[list[Group], tuple[np.ndarray, np.ndarray]]:
        """The models the uncounted images ``imgs`` would make with the counted ones, and the
        edges they would add (pairs of image ids)."""
        t = self.table
        new_e, old_e, ents, rate_main = self.scan(imgs, self.main)
        ia, ib = entry_pairs(t, ents)  # among the new images themselves
        ja, jb = self.edges(ia, ib)
        n_new = imgs.size
        local = np.full(t.n_images, -1, dtype=np.int64)
        local[imgs] = np.arange(n_new)
        touched = distinct(self.comp[old_e])
        tok = n_new + np.searchsorted(touched, self.comp[old_e])
        lab = components(n_new + touched.size, np.r_[local[new_e], local[ja]],
                         np.r_[tok, local[jb]])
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
            prob_new = support_probability(rate[changed], self.params.dense)
            prob_old = support_probability(base.rate[changed], self.params.dense)
            delta = float(np.sum(w * (prob_new - prob_old
                                      + eps * ((shown[changed] > 0).astype(float)
                                               - (base.shown[changed] > 0)))))
            groups.append(Group(g_imgs.tolist(), absorbed, rate, shown, base.value + delta,
                                 changed))
        return groups, (np.r_[new_e, ja], np.r_[old_e, jb])

    def value_after(self, groups: list[Group]) -> float:
        absorbed = {c for g in groups for c in g.absorbed}
        best = max((m.value for c, m in self.models.items() if c not in absorbed), default=0.0)
        return max([best, *(g.value for g in groups)])

    def commit(self, planned: tuple[list[Group], tuple[np.ndarray, np.ndarray]],
                imgs: np.ndarray) -> None:
        """Apply :meth:`_plan_add`'s outcome for the new images ``imgs``."""
        t = self.table
        groups, (ea_, eb_) = planned
        ents = entries_of_images(t, imgs)
        old_main = self.models.get(self.main)
        old_members = old_main.members if old_main is not None else set()
        changed = [ents]
        for a, b in zip(ea_.tolist(), eb_.tolist(), strict=True):
            self.adj.setdefault(a, set()).add(b)
            self.adj.setdefault(b, set()).add(a)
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
            pieces = connected_pieces(rest, self.adj)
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
            for nb in self.adj.pop(i, set()):
                self.adj.get(nb, set()).discard(i)
        self.comp[imgs] = -1
        ents = entries_of_images(t, imgs)
        self.drop_entries(ents)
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
        a, b = self.edges(ea, eb)
        self.adj = {}
        for x, y in zip(a.tolist(), b.tolist(), strict=True):
            self.adj.setdefault(x, set()).add(y)
            self.adj.setdefault(y, set()).add(x)
        local = np.full(t.n_images, -1, dtype=np.int64)
        local[images] = np.arange(images.size)
        lab = components(images.size, local[a], local[b])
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
        self.pick_main()
        self.touch_all()
