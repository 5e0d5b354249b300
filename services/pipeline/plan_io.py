"""Plans in and out: planner ``Plan`` <-> ``schemas.plan.Plan``, plan files, image-command CSV,
and GeoJSON of the rover's positions.

A plan read back is checked against the instance it claims to belong to; every refusal is a
``UserError`` naming the file (when there is one) and the field.
"""

from __future__ import annotations

import csv
import json
from datetime import datetime, timedelta
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
from pydantic import BaseModel, ValidationError

from planner.feasibility import route_distance_m
from planner.plan import Plan, Visit
from planner.problem import Instance
from schemas import plan as wire
from services.pipeline.errors import UserError

if TYPE_CHECKING:
    from ground.geometry import SceneGeometry
    from services.pipeline.prepare import Prepared


def _start_utc(instance: Instance) -> datetime:
    return datetime.fromisoformat(instance.mission_start_utc.replace("Z", "+00:00"))


def _utc(start: datetime, t_s: float) -> datetime:
    return start + timedelta(seconds=float(t_s))


def visit_images(instance: Instance, visit: Visit, start: datetime) -> tuple[wire.PlannedImage, ...]:
    """The images of a visit, in order, each taking an equal share of the service time."""
    node = visit.node
    imgs = range(*instance.images_of(node).indices(instance.n_images))
    views = instance.views_of(node)
    v_patch = instance.view_patch[views]
    v_img = instance.view_image[views]
    v_rat = instance.view_ratings_deg[views]
    n = max(len(imgs), 1)
    each_s = float(instance.node_service_s[node]) / n
    site = instance.site_names[int(instance.node_site[node])]
    out = []
    for j, i in enumerate(imgs):
        mine = v_img == i
        t_s = visit.start_s + j * each_s
        out.append(wire.PlannedImage(
            image=int(i), t_s=float(t_s), time_utc=_utc(start, t_s), site=site,
            pan_deg=float(instance.image_pan_deg[i]), tilt_deg=float(instance.image_tilt_deg[i]),
            # tolist() converts to Python ints in C; per-element int() was the scheduler's
            # largest cost in encoding a plan
            patches=tuple(v_patch[mine].tolist()),
            ratings_deg=tuple(map(tuple, v_rat[mine].tolist()))))
    return tuple(out)


def plan_to_wire(instance: Instance, plan: Plan, *, version: int = 0,
                 based_on_state_seq: int | None = None, sender: str = "planner", seq: int = 0,
                 made_at_s: float = 0.0, score: Any | None = None,
                 state: Any | None = None) -> wire.Plan:
    """The exchanged form of a planner plan (``score``: a ``planner.scoring.Score``; computed if None)."""
    from planner.scoring import score_plan

    start = _start_utc(instance)
    visits = []
    for v in plan.visits:
        n = v.node
        visits.append(wire.PlannedVisit(
            division=int(instance.node_division[n]),
            site=instance.site_names[int(instance.node_site[n])],
            arrive_s=float(v.arrive_s), start_s=float(v.start_s), depart_s=float(v.depart_s),
            arrive_utc=_utc(start, v.arrive_s), start_utc=_utc(start, v.start_s),
            depart_utc=_utc(start, v.depart_s), images=visit_images(instance, v, start)))
    sc = score if score is not None else score_plan(instance, plan, state)
    summary = score_summary(sc, route_distance_m(instance, plan.nodes, state),
                            sum(len(v.images) for v in visits))
    return wire.Plan(
        sender=sender, seq=seq, scenario=instance.name, instance_hash=instance.input_hash,
        solver=plan.solver, version=version, based_on_state_seq=based_on_state_seq,
        made_at_s=float(made_at_s), mission_start_utc=start,
        division_length_s=float(instance.division_length_s),
        rating_names=tuple(instance.rating_names), solve_time_s=float(plan.solve_time_s),
        visits=tuple(visits), score=summary)


def score_summary(score: Any, distance_m: float, n_images: int) -> wire.ScoreSummary:
    """The exchanged headline figures of one rover's plan or a team's
    (``services.pipeline.team_io``): ``score`` (a ``planner.scoring.Score`` or the model
    objective's) with the distance driven ``distance_m`` and the images taken ``n_images``."""
    return wire.ScoreSummary(
        objective=score.summary().get("objective", "optwind"),
        total=float(score.total), max_value=float(score.max_value),
        model_value_pct=float(score.model_value_pct), n_zero=score.n_zero,
        n_single=score.n_single, n_pair=score.n_pair, distance_m=float(distance_m),
        n_images=n_images)


def plan_from_wire(instance: Instance, msg: wire.Plan, *, source: str = "plan") -> Plan:
    """The planner plan of an exchanged plan, refusing one that does not belong to ``instance``.

    Checks: the instance hash; every visit's division in range, site known, (division, site)
    a node; no time before the mission start (seconds or UTC); every image and patch id an
    image/patch of that node. Errors name ``source`` and the field, e.g.
    ``plan.json: visits.3.site: unknown site 'X9' (sites: ...)``.
    """
    def bad(field: str, what: str) -> UserError:
        return UserError(f"{source}: {field}: {what}")

    if msg.instance_hash != instance.input_hash:
        raise bad("instance_hash", f"the plan is for instance {msg.instance_hash!r}, not "
                                   f"{instance.input_hash!r} ({instance.name}); plan it again")
    start = _start_utc(instance)
    site_index = {name: i for i, name in enumerate(instance.site_names)}
    visits = []
    for i, v in enumerate(msg.visits):
        f = f"visits.{i}"
        if not 0 <= v.division < instance.n_divisions:
            raise bad(f"{f}.division", f"division {v.division} is out of range "
                                       f"0..{instance.n_divisions - 1}")
        if v.site not in site_index:
            shown = ", ".join(instance.site_names[:10])
            raise bad(f"{f}.site", f"unknown site {v.site!r} (sites: {shown}"
                                   f"{', ...' if instance.n_sites > 10 else ''})")
        node = instance.node_index(v.division, site_index[v.site])
        if node < 0:
            raise bad(f, f"(division {v.division}, site {v.site!r}) is not a node of the "
                         "instance (no qualifying view there)")
        for name in ("arrive", "start", "depart"):
            if getattr(v, f"{name}_utc") < start:
                raise bad(f"{f}.{name}_utc", f"{getattr(v, f'{name}_utc').isoformat()} is before "
                                             f"the mission start {instance.mission_start_utc}")
        allowed_img = set(range(*instance.images_of(node).indices(instance.n_images)))
        node_patches = set(instance.view_patch[instance.views_of(node)].tolist())
        for j, im in enumerate(v.images):
            if im.image not in allowed_img:
                raise bad(f"{f}.images.{j}.image", f"image {im.image} is not an image of this "
                                                   f"node (expected one of {sorted(allowed_img)})")
            for k in im.patches:
                if not 0 <= k < instance.n_patches:
                    raise bad(f"{f}.images.{j}.patches", f"patch id {k} does not exist "
                                                         f"(0..{instance.n_patches - 1})")
                if k not in node_patches:
                    raise bad(f"{f}.images.{j}.patches", f"patch {k} has no qualifying view "
                                                         "at this node")
            if im.time_utc < start:
                raise bad(f"{f}.images.{j}.time_utc", "before the mission start "
                                                      f"{instance.mission_start_utc}")
        visits.append(Visit(node, v.arrive_s, v.start_s, v.depart_s))
    return Plan(visits=tuple(visits), solver=msg.solver, solve_time_s=msg.solve_time_s)


# ----- files -------------------------------------------------------------------------------

def write_plan_file(path: Path, msg: wire.Plan | wire.TeamPlan) -> Path:
    """Write one rover's plan or a team's (``services.pipeline.team_io``) as its JSON."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(msg.model_dump_json(indent=1))
    return path


_Message = TypeVar("_Message", bound=BaseModel)


def read_message_file(path: Path, model: type[_Message], what: str) -> _Message:
    """The ``model`` message (``wire.Plan``, ``wire.TeamPlan``) in a file, not yet checked
    against any instance; a file that is missing, unreadable or not such a message is a
    ``UserError`` naming the file (``what`` it should be, e.g. ``plan file``) and the first
    field at fault."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise UserError(f"{path}: no such {what}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: cannot read the {what} ({exc})") from None
    try:
        return model.model_validate_json(text)
    except ValidationError as exc:
        err = exc.errors(include_url=False)[0]
        loc = ".".join(str(p) for p in err["loc"]) or "(top level)"
        raise UserError(f"{path}: {loc}: {err['msg']}" + (f" ({len(exc.errors())} problems)"
                                                          if len(exc.errors()) > 1 else "")) from None


def read_plan_file(path: Path, instance: Instance) -> tuple[wire.Plan, Plan]:
    """Read a plan file and check it against ``instance`` (errors name the file and field)."""
    msg = read_message_file(path, wire.Plan, "plan file")
    return msg, plan_from_wire(instance, msg, source=str(path))


CSV_COLUMNS = ("time_utc", "t_s", "site", "pan_deg", "tilt_deg", "patch_ids")


def write_image_csv(path: Path, msg: wire.Plan) -> Path:
    """One row per image command: UTC time, mission seconds, site, pan, tilt, patch ids (space-separated)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        for v in msg.visits:
            for im in v.images:
                w.writerow([im.time_utc.isoformat().replace("+00:00", "Z"), f"{im.t_s:.1f}",
                            im.site, f"{im.pan_deg:.2f}", f"{im.tilt_deg:.2f}",
                            " ".join(str(k) for k in im.patches)])
    return path


def rover_positions_geojson(msg: wire.Plan, instance: Instance, *, body: str,
                            latitude_deg: float, longitude_deg: float) -> dict:
    """GeoJSON FeatureCollection: a Point per visit and the route as a LineString (lon, lat).

    Site-frame metres become longitude/latitude about the pit centre on the body's mean sphere
    (``planner.kml.local_m_to_latlon``).
    """
    from planner.kml import body_radius_m, local_m_to_latlon

    idx = {name: i for i, name in enumerate(instance.site_names)}
    start_site = instance.site_names[instance.start_site]
    names = [start_site] + [v.site for v in msg.visits]
    xy = np.array([instance.site_xyz_m[idx[n], :2] for n in names], dtype=float).reshape(-1, 2)
    latlon = local_m_to_latlon(xy, latitude_deg, longitude_deg, body_radius_m(body))
    lat, lon = latlon[:, 0], latlon[:, 1]
    feats: list[dict] = [{
        "type": "Feature",
        "geometry": {"type": "Point", "coordinates": [float(lon[0]), float(lat[0])]},
        "properties": {"order": 0, "site": start_site, "kind": "start",
                       "time_utc": msg.mission_start_utc.isoformat()}}]
    for i, v in enumerate(msg.visits, start=1):
        feats.append({
            "type": "Feature",
            "geometry": {"type": "Point", "coordinates": [float(lon[i]), float(lat[i])]},
            "properties": {"order": i, "site": v.site, "kind": "visit", "division": v.division,
                           "arrive_utc": v.arrive_utc.isoformat(),
                           "depart_utc": v.depart_utc.isoformat(), "images": len(v.images)}})
    feats.append({"type": "Feature",
                  "geometry": {"type": "LineString",
                               "coordinates": [[float(a), float(b)] for a, b in zip(lon, lat, strict=True)]},
                  "properties": {"kind": "route", "scenario": msg.scenario, "body": body}})
    return {"type": "FeatureCollection", "features": feats}


def write_geojson(path: Path, msg: wire.Plan, instance: Instance, **where: Any) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rover_positions_geojson(msg, instance, **where), indent=1))
    return path


# ----- ground's typed inputs -----------------------------------------------------------------

def traverse_predecessors(site_xyz_m: np.ndarray, edges: np.ndarray,
                          distance_m: np.ndarray, arcs: np.ndarray | None = None) -> np.ndarray:
    """(L, L) shortest-path predecessors over the traverse graph (scipy's convention).

    Each edge weighs the instance's path length between its ends (``distance_m``), so every
    path found is as long as the distance the planner charges for it. ``arcs`` (A, 2), when
    given, are the drivable directions (a traverse with interior sites is directed): the
    paths then follow them only.
    """
    if arcs is not None:
        edges = arcs
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import shortest_path

    n = len(site_xyz_m)
    e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    if len(e) == 0:
        return np.full((n, n), -9999, dtype=np.int64)
    w = np.asarray(distance_m, dtype=float)[e[:, 0], e[:, 1]]
    w = np.where(np.isfinite(w) & (w > 0), w,
                 np.linalg.norm(site_xyz_m[e[:, 0]] - site_xyz_m[e[:, 1]], axis=1) + 1e-9)
    graph = csr_matrix((w, (e[:, 0], e[:, 1])), shape=(n, n))
    _, pred = shortest_path(graph, method="D", directed=arcs is not None,
                            return_predecessors=True)
    return np.asarray(pred, dtype=np.int64)


def scene_geometry(prepared: Prepared) -> SceneGeometry:
    """The :class:`ground.geometry.SceneGeometry` of a ``services.pipeline.prepare.Prepared``.

    This is where the pipeline's layouts become ground's: incidence (K, P) -> (P, K), the
    traverse graph -> path predecessors, floor patches -> ``patch_on_wall``.
    """
    from ground.geometry import SceneGeometry

    g, inst, s = prepared.geometry, prepared.instance, prepared.scenario
    start = _start_utc(inst)
    names = tuple(g.patch_label_names)
    floor = names.index("floor") if "floor" in names else -1
    return SceneGeometry(
        vertices_m=np.asarray(g.mesh_vertices_m, dtype=float),
        faces=np.asarray(g.mesh_faces, dtype=np.int64),
        patch_corners_m=np.asarray(g.patch_corners_m, dtype=float),
        patch_centre_m=np.asarray(g.patch_centre_m, dtype=float),
        site_names=tuple(g.site_names), site_xyz_m=np.asarray(g.site_xyz_m, dtype=float),
        mission_start_utc=start, division_length_s=float(inst.division_length_s),
        sun_in_site=np.asarray(g.sun_in_site, dtype=float),
        incidence_deg=np.asarray(g.incidence_deg, dtype=float).T,  # stored (K, P)
        score_single=np.asarray(inst.score_single, dtype=float),
        camera_fov_deg=(float(s.camera.fov_h_deg), float(s.camera.fov_v_deg)),
        patch_azimuth_deg=np.asarray(g.patch_azimuth_deg, dtype=float),
        patch_depth_m=np.asarray(g.patch_depth_m, dtype=float),
        rim_xy_m=np.asarray(g.rim_xy_m, dtype=float),
        camera_xyz_m=np.asarray(g.camera_xyz_m, dtype=float),
        patch_normal=np.asarray(g.patch_normal, dtype=float),
        patch_on_wall=np.asarray(g.patch_label) != floor,
        traverse_edges=np.asarray(g.traverse_edges, dtype=np.int64).reshape(-1, 2),
        traverse_predecessor=traverse_predecessors(np.asarray(g.site_xyz_m, dtype=float),
                                                   g.traverse_edges, inst.distance_m,
                                                   g.traverse_arcs))


# ----- KML out ---------------------------------------------------------------------------------

def plan_kml(msg: wire.Plan, instance: Instance, *, body: str, latitude_deg: float,
             longitude_deg: float, patch_corners_m: np.ndarray,
             route_xy_m: np.ndarray | None = None) -> str:
    """KML of a plan in the body's longitude and latitude: the route, the sites and the
    image footprints (Google Earth's Moon and Mars modes read it).

    Site-frame metres become longitude/latitude about the pit centre on the body's mean
    sphere (``planner.kml.local_m_to_latlon``, the inverse of the reader's convention).

    Parameters
    ----------
    patch_corners_m : (P, 4, 3) float
        Patch corners (site frame): an image's footprint is the outline, seen from above, of
        the patches it serves (their corners' convex hull).
    route_xy_m : (R, 2) float, optional
        The route as driven (along the traverse graph, :func:`route_xy_along_traverse`);
        default: straight between visits.
    """
    from fastkml import kml
    from fastkml.containers import Document, Folder
    from fastkml.features import Placemark
    from pygeoif.geometry import LineString, Point, Polygon

    from planner.kml import body_radius_m, local_m_to_latlon

    radius = body_radius_m(body)

    def lonlat(xy: np.ndarray) -> list[tuple[float, float]]:
        ll = local_m_to_latlon(np.asarray(xy, dtype=float).reshape(-1, 2), latitude_deg,
                               longitude_deg, radius)
        return [(float(lon), float(lat)) for lat, lon in ll]

    idx = {name: i for i, name in enumerate(instance.site_names)}
    xyz = np.asarray(instance.site_xyz_m, dtype=float)
    start = instance.site_names[instance.start_site]
    if route_xy_m is None:
        route_xy_m = xyz[[idx[start]] + [idx[v.site] for v in msg.visits], :2]
    doc = Document(name=f"{msg.scenario} plan ({msg.solver or 'plan'})",
                   description=f"skylight plan on the {body}, site-frame metres about "
                               f"lat {latitude_deg:g}, lon {longitude_deg:g} on a sphere of "
                               f"radius {radius:.0f} m")
    route = Folder(name="route")
    route.append(Placemark(name="route", description=f"{len(msg.visits)} visits",
                           geometry=LineString(lonlat(route_xy_m))))
    doc.append(route)
    sites = Folder(name="sites")
    visited = {v.site for v in msg.visits} | {start}
    for name in instance.site_names:
        if name not in visited:
            continue
        (pt,) = lonlat(xyz[idx[name], :2])
        visits = [v for v in msg.visits if v.site == name]
        text = "start" if name == start else ""
        text += "; ".join(f"visit {msg.visits.index(v) + 1}: division {v.division}, "
                          f"{v.arrive_utc.isoformat()} to {v.depart_utc.isoformat()}, "
                          f"{len(v.images)} images" for v in visits)
        sites.append(Placemark(name=name, description=text,
                               geometry=Point(*pt)))
    doc.append(sites)
    shots = Folder(name="image footprints")
    corners = np.asarray(patch_corners_m, dtype=float)
    for v in msg.visits:
        for im in v.images:
            outline = (_hull_xy(corners[list(im.patches), :, :2].reshape(-1, 2))
                       if im.patches else None)
            if outline is None or len(outline) < 3:
                continue
            ring = lonlat(np.vstack([outline, outline[:1]]))
            shots.append(Placemark(
                name=f"image {im.image} at {v.site}",
                description=f"{im.time_utc.isoformat()}, pan {im.pan_deg:.1f}°, tilt "
                            f"{im.tilt_deg:.1f}°, {len(im.patches)} patches",
                geometry=Polygon(ring)))
    doc.append(shots)
    root = kml.KML(features=[doc])
    return root.to_string(prettyprint=True)


def route_xy_along_traverse(prepared: Prepared, msg: wire.Plan) -> np.ndarray:
    """(R, 2) east/north of a plan's route from the start site through its visits, along
    the traverse graph (the path the planner's distances are measured on)."""
    geom = scene_geometry(prepared)
    inst = prepared.instance
    idx = {name: i for i, name in enumerate(inst.site_names)}
    order = geom.route_path([inst.start_site] + [idx[v.site] for v in msg.visits])
    return np.asarray(geom.site_xyz_m, dtype=float)[order, :2]


def _hull_xy(points: np.ndarray) -> np.ndarray | None:
    """Convex hull (M, 2) of points (N, 2), counter-clockwise; a small square around fewer
    than three distinct points."""
    pts = np.unique(np.round(np.asarray(points, dtype=float), 6), axis=0)
    if len(pts) < 3:
        c = pts.mean(axis=0)
        return c + np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = ConvexHull(pts)
    except QhullError:  # collinear: widen it a little
        c = pts.mean(axis=0)
        return c + np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
    return pts[hull.vertices]


def write_kml(path: Path, msg: wire.Plan, instance: Instance, **where: Any) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(plan_kml(msg, instance, **where), encoding="utf-8")
    return path


def arrived_images(instance: Instance, plan: Plan, images: list) -> list:
    """``images`` (the plan's planned images, each with its instance ``image`` index) less
    those that do not arrive home by the mission end under the instance's data budget
    (:mod:`planner.downlink`, the plan's own times); all of them without a budget."""
    if not instance.has_data_budget:
        return images
    from planner.downlink import downlink_of

    dl = downlink_of(instance, plan.visits)
    home = set(dl.image[dl.arrived].tolist())
    return [img for img in images if int(img.image) in home]
