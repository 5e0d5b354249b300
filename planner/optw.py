"""Reader of the KU Leuven OPTW benchmark format, as an OPTWIND :class:`Instance`.

The classic Orienteering Problem with Time Windows (one route, return to the depot by
``Tmax``) is OPTWIND with one patch per node, no stereo value and a depot return leg. The
format and the distance convention are those of ``scenarios/optw/README.md`` (Righini &
Salani's instances from Solomon's and Cordeau's VRPTW sets):

- the header is the first 6 whitespace-separated tokens (only the third, ``N``, matters);
- then ``N + 1`` rows ``i x y d S f a [a ints] O C``, row 0 the depot; the time window is the
  **last two** tokens of a row (rows vary in length); the depot's ``C`` is ``Tmax``;
- travel time equals distance; distances are Euclidean **truncated** to one decimal for the
  Solomon-based sets and to two decimals for the Cordeau-based sets (``pr*``).

Truncation is done in exact integer arithmetic on the decimal coordinates (``math.isqrt``), so
a distance that is mathematically ``12.3`` never becomes ``12.2`` through floating point.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from pathlib import Path

import numpy as np

from planner.problem import Instance

#: Decimals kept by the distance truncation, per benchmark family.
SOLOMON_DECIMALS = 1
CORDEAU_DECIMALS = 2

#: Instances whose runs chose the routing solver's defaults (``RoutingParams``, and the compiled
#: search's restart rule): Cordeau's pr02-pr10 and the Solomon 100-customer set (which of those
#: were run is not recorded, so all 29 count as tuning). Gaps on these are in-sample;
#: ``skylight bench optw`` reports the rest apart, as held out (docs/results/optw.md).
TUNING_INSTANCES: frozenset[str] = frozenset(
    [f"pr{i:02d}" for i in range(2, 11)]
    + [f"c1{i:02d}" for i in range(1, 10)]
    + [f"r1{i:02d}" for i in range(1, 13)]
    + [f"rc1{i:02d}" for i in range(1, 9)])


@dataclass(frozen=True)
class BestKnown:
    """A row of ``bks.csv``: the best-known score of one instance."""

    instance: str
    customers: int
    best_known_score: float
    proven_optimal: bool


def used_for_tuning(name: str) -> bool:
    """Whether instance ``name`` (a file stem such as ``pr03``) tuned routing's defaults."""
    return Path(name).stem in TUNING_INSTANCES


def distance_decimals_for(name: str) -> int:
    """Decimals of the truncated distance for an instance called ``name`` (``pr*``: Cordeau)."""
    return CORDEAU_DECIMALS if Path(name).stem.lower().startswith("pr") else SOLOMON_DECIMALS


def _decimal(token: str, path: Path, line_no: int, what: str) -> Decimal:
    try:
        value = Decimal(token)
    except InvalidOperation:
        raise ValueError(f"{path}:{line_no}: {what} {token!r} is not a number") from None
    if not value.is_finite():
        raise ValueError(f"{path}:{line_no}: {what} {token!r} is not a finite number")
    return value


def truncated_distances(x: list[Decimal], y: list[Decimal], decimals: int) -> np.ndarray:
    """All-pairs Euclidean distances truncated to ``decimals`` decimals, exactly.

    Parameters
    ----------
    x, y : list of Decimal, length L
        Coordinates as written in the file (any number of decimals).
    decimals : int
        Decimals kept: ``floor(10**decimals * e) / 10**decimals``.

    Returns
    -------
    (L, L) float ndarray
        Distances; each is ``k / 10**decimals`` for an integer ``k``.
    """
    if decimals < 0:
        raise ValueError(f"decimals must be >= 0, got {decimals}")
    # coordinates as integers in units of 10**-p, p = most decimals written
    p = max([0] + [-int(v.as_tuple().exponent) for v in x + y])
    xi = [int(v.scaleb(p)) for v in x]
    yi = [int(v.scaleb(p)) for v in y]
    n = len(xi)
    k = np.zeros((n, n), dtype=np.int64)
    for a in range(n):
        for b in range(a + 1, n):
            sq = (xi[a] - xi[b]) ** 2 + (yi[a] - yi[b]) ** 2  # in 10**(-2p)
            # floor(sqrt(sq) * 10**(decimals - p)), in integers only
            if decimals >= p:
                ticks = math.isqrt(sq * 10 ** (2 * (decimals - p)))
            else:
                ticks = math.isqrt(sq) // 10 ** (p - decimals)
            k[a, b] = k[b, a] = ticks
    return k / 10.0**decimals


def read_optw(path: str | Path, *, decimals: int | None = None) -> Instance:
    """Read one OPTW benchmark file as an :class:`Instance`.

    Parameters
    ----------
    path : path
        A file in the KU Leuven OPTW format (see the module docstring).
    decimals : int, optional
        Decimals of the truncated distances; default from the file name
        (:func:`distance_decimals_for`).

    Returns
    -------
    Instance
        Site 0 is the depot (start and end site, ``end_by_s = Tmax``); site ``i`` and patch
        ``i - 1`` belong to customer ``i``; node ``i - 1`` visits customer ``i`` in the single
        division (length ``Tmax``) with window ``[O, C]`` on the start of service, service
        ``d`` and ``score_single = S``. Speed is 1 (travel time = distance), no distance caps.

    Raises
    ------
    ValueError
        Naming the file and line when the file does not follow the format.
    """
    path = Path(path)
    if decimals is None:
        decimals = distance_decimals_for(path.name)
    try:
        lines = path.read_text().splitlines()
    except UnicodeDecodeError as exc:
        raise ValueError(f"{path}: not a text file ({exc})") from None
    header: list[str] = []
    i = 0
    while i < len(lines) and len(header) < 6:
        header.extend(lines[i].split())
        i += 1
    if len(header) != 6:
        raise ValueError(f"{path}: the header must be 6 whitespace-separated tokens on the first "
                         f"lines (k v N t / D Q), found {len(header)} before line {i + 1}")
    try:
        n_customers = int(header[2])
    except ValueError:
        raise ValueError(f"{path}:1: N (third header token) must be an integer, got "
                         f"{header[2]!r}") from None
    if n_customers < 1:
        raise ValueError(f"{path}:1: N (third header token) must be >= 1, got {n_customers}")
    rows: list[tuple[int, list[str]]] = []
    for line_no in range(i + 1, len(lines) + 1):
        tokens = lines[line_no - 1].split()
        if tokens:
            rows.append((line_no, tokens))
    if len(rows) < n_customers + 1:
        raise ValueError(f"{path}: expected {n_customers + 1} node rows (depot + N = "
                         f"{n_customers} customers), found {len(rows)}")
    if len(rows) > n_customers + 1:
        raise ValueError(f"{path}:{rows[n_customers + 1][0]}: unexpected row after the "
                         f"{n_customers + 1} node rows")
    xs, ys, service, score, open_, close = [], [], [], [], [], []
    for expected_id, (line_no, tokens) in enumerate(rows):
        if len(tokens) < 7:
            raise ValueError(f"{path}:{line_no}: a node row needs at least 'i x y d S O C' "
                             f"(7 tokens), found {len(tokens)}")
        if tokens[0] != str(expected_id):
            raise ValueError(f"{path}:{line_no}: node id {tokens[0]!r}, expected {expected_id}")
        xs.append(_decimal(tokens[1], path, line_no, "x"))
        ys.append(_decimal(tokens[2], path, line_no, "y"))
        service.append(float(_decimal(tokens[3], path, line_no, "service duration d")))
        score.append(float(_decimal(tokens[4], path, line_no, "score S")))
        open_.append(float(_decimal(tokens[-2], path, line_no, "window open O")))
        close.append(float(_decimal(tokens[-1], path, line_no, "window close C")))
        if close[-1] < open_[-1]:
            raise ValueError(f"{path}:{line_no}: window close C={tokens[-1]} is before "
                             f"open O={tokens[-2]}")
        if service[-1] < 0 or score[-1] < 0:
            raise ValueError(f"{path}:{line_no}: service d and score S must be >= 0")
    t_max = close[0]
    if t_max <= 0:
        raise ValueError(f"{path}:{rows[0][0]}: the depot's C (Tmax) must be > 0, got {t_max}")
    dist = truncated_distances(xs, ys, decimals)
    n, l_ = n_customers, n_customers + 1
    sites_xyz = np.column_stack([np.array(xs, dtype=float), np.array(ys, dtype=float),
                                 np.zeros(l_)])
    idx = np.arange(n, dtype=np.int64)
    scores = np.array(score[1:], dtype=float)
    return Instance(
        name=path.stem, mission_start_utc="2000-01-01T00:00:00Z",
        division_length_s=t_max, n_divisions=1, division_sun_up=np.ones(1, dtype=bool),
        site_names=("depot",) + tuple(f"c{j}" for j in range(1, l_)), site_xyz_m=sites_xyz,
        distance_m=dist, start_site=0, speed_m_per_s=1.0,
        max_total_distance_m=float("inf"), max_distance_per_division_m=float("inf"),
        node_division=np.zeros(n, dtype=np.int64), node_site=idx + 1,
        node_open_s=np.array(open_[1:], dtype=float),
        node_close_s=np.array(close[1:], dtype=float),
        node_service_s=np.array(service[1:], dtype=float),
        node_image_ptr=np.arange(n + 1, dtype=np.int64),
        image_pan_deg=np.zeros(n), image_tilt_deg=np.zeros(n),
        node_view_ptr=np.arange(n + 1, dtype=np.int64), view_patch=idx.copy(),
        view_ratings_deg=np.zeros((n, 0), dtype=np.int32), view_image=idx.copy(),
        n_patches=n, patch_label=np.zeros(n, dtype=np.int64), patch_label_names=("customer",),
        score_single=scores, score_stereo=np.zeros(n), best_score=scores.copy(),
        rating_names=(), abs_min_deg=np.zeros(0), abs_max_deg=np.zeros(0),
        rel_min_deg=np.zeros(0), rel_max_deg=np.zeros(0),
        end_site=0, end_by_s=t_max,
        meta={"source": str(path), "format": "optw", "distance_decimals": decimals},
    )


def read_bks(path: str | Path) -> dict[str, BestKnown]:
    """Read ``bks.csv`` (``instance,customers,best_known_score,proven_optimal``) by instance."""
    path = Path(path)
    out: dict[str, BestKnown] = {}
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        expected = {"instance", "customers", "best_known_score", "proven_optimal"}
        if reader.fieldnames is None or not expected <= set(reader.fieldnames):
            raise ValueError(f"{path}:1: header must contain {sorted(expected)}, got "
                             f"{reader.fieldnames}")
        for row in reader:
            line_no = reader.line_num
            try:
                out[row["instance"]] = BestKnown(
                    instance=row["instance"], customers=int(row["customers"]),
                    best_known_score=float(row["best_known_score"]),
                    proven_optimal=row["proven_optimal"].strip().lower() in ("yes", "true", "1"))
            except (TypeError, ValueError):
                raise ValueError(f"{path}:{line_no}: customers must be an integer and "
                                 f"best_known_score a number, got {row}") from None
    return out


def read_bks_team(path: str | Path) -> dict[tuple[str, int], float]:
    """Read ``bks_team.csv`` (``instance,vehicles,best_known_score``): the team OPTW's
    best-known scores by (instance, number of routes)."""
    path = Path(path)
    out: dict[tuple[str, int], float] = {}
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        expected = {"instance", "vehicles", "best_known_score"}
        if reader.fieldnames is None or not expected <= set(reader.fieldnames):
            raise ValueError(f"{path}:1: header must contain {sorted(expected)}, got "
                             f"{reader.fieldnames}")
        for row in reader:
            try:
                key = (row["instance"], int(row["vehicles"]))
                out[key] = float(row["best_known_score"])
            except (TypeError, ValueError):
                raise ValueError(f"{path}:{reader.line_num}: vehicles must be an integer and "
                                 f"best_known_score a number, got {row}") from None
            if key[1] < 1:
                raise ValueError(f"{path}:{reader.line_num}: vehicles must be >= 1, got {row}")
    return out
