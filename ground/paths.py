"""Entity paths of a skylight recording, in one place so scene, blueprint and tests agree.

Layout (``<r>`` is a rover id)::

    world                         site frame, metres, RIGHT_HAND_Z_UP (static)
    world/pit                     the terrain mesh around the pit (static)
    world/sites                   candidate sites, labelled on hover (static)
    world/sun                     sun direction at the current division
    world/lighting                patches coloured by incidence at the current division
    world/coverage/<r>            patches coloured by coverage state (none / single / stereo)
    world/rovers/<r>/plan         planned route along the traverse graph, per plan version
    world/rovers/<r>/plan_changes visits the latest plan added (green) and dropped (red)
    world/rovers/<r>/trail        route driven so far, along the traverse graph
    world/rovers/<r>/position     rover position over time
    world/rovers/<r>/planned_camera, planned_rays   a plan recording's images
    world/images/<r>/camera       the frustum of the latest image
    world/images/<r>/rays         rays from the camera to the patches it served
    world/images/<r>/taken        every image as a short arrow along its view: green
                                  accepted, red rejected
    map                           2-D top view: x east, y south (north up on screen)
    map/rim, map/traverse, map/sites, map/sun (current division), map/sun_divisions
    map/rovers/<r>/plan, map/rovers/<r>/trail, map/rovers/<r>/position
    wall/coverage/<r>             the unrolled wall (azimuth x depth) by coverage, over time
    wall/lighting                 the unrolled wall by incidence, per division
    wall/pairs                    a team: the unrolled wall by whose images made each stereo
                                  pair (a rover's colour, or the across-rovers colour)
    pairs                         a team: the table of every pair's two images
    metrics/model_value_pct/<r>/achieved, metrics/model_value_pct/<r>/projected   (%)
    metrics/distance_m/<r>        distance driven (m)
    metrics/images/<r>/accepted, metrics/images/<r>/rejected                     (counts)
    metrics/replan_latency_s/<r>  (s)
    tracks/<r>/mode, link, scheduler, faults      states on the timeline
    alerts/<r>                    faults and rejected messages, grouped and counted
    events/<r>                    text log

One unit per ``metrics/<quantity>`` subtree, so each plot of the blueprint takes a subtree
whole (Rerun's path filters allow ``**`` only at the end).
"""

from __future__ import annotations

WORLD = "world"
PIT = "world/pit"
SITES = "world/sites"
SUN = "world/sun"
LIGHTING = "world/lighting"
COVERAGE = "world/coverage"
ROVERS = "world/rovers"
IMAGES = "world/images"
MAP = "map"
MAP_RIM = "map/rim"
MAP_TRAVERSE = "map/traverse"
MAP_SITES = "map/sites"
MAP_SUN = "map/sun"
MAP_SUN_DIVISIONS = "map/sun_divisions"
WALL = "wall"
WALL_LIGHTING = "wall/lighting"
WALL_PAIRS = "wall/pairs"
PAIRS = "pairs"
METRICS = "metrics"
VALUE = "metrics/model_value_pct"
DISTANCE = "metrics/distance_m"
IMAGE_COUNTS = "metrics/images"
LATENCY = "metrics/replan_latency_s"
STORAGE = "metrics/stored_MB"
TRACKS = "tracks"
ALERTS = "alerts"
EVENTS = "events"


def coverage(rover: str) -> str:
    return f"{COVERAGE}/{rover}"


def plan(rover: str) -> str:
    return f"{ROVERS}/{rover}/plan"


def plan_changes(rover: str) -> str:
    return f"{ROVERS}/{rover}/plan_changes"


def trail(rover: str) -> str:
    return f"{ROVERS}/{rover}/trail"


def position(rover: str) -> str:
    return f"{ROVERS}/{rover}/position"


def planned_camera(rover: str) -> str:
    return f"{ROVERS}/{rover}/planned_camera"


def planned_rays(rover: str) -> str:
    # beside the camera, never under it: nothing 3-D may sit under a pinhole entity
    return f"{ROVERS}/{rover}/planned_rays"


def camera(rover: str) -> str:
    return f"{IMAGES}/{rover}/camera"


def rays(rover: str) -> str:
    return f"{IMAGES}/{rover}/rays"


def taken(rover: str) -> str:
    return f"{IMAGES}/{rover}/taken"


def map_plan(rover: str) -> str:
    return f"{MAP}/rovers/{rover}/plan"


def map_trail(rover: str) -> str:
    return f"{MAP}/rovers/{rover}/trail"


def map_position(rover: str) -> str:
    return f"{MAP}/rovers/{rover}/position"


def wall_coverage(rover: str) -> str:
    return f"{WALL}/coverage/{rover}"


def value(rover: str, series: str) -> str:
    return f"{VALUE}/{rover}/{series}"


def distance(rover: str) -> str:
    return f"{DISTANCE}/{rover}"


def image_count(rover: str, which: str) -> str:
    return f"{IMAGE_COUNTS}/{rover}/{which}"


def latency(rover: str) -> str:
    return f"{LATENCY}/{rover}"


def storage(rover: str) -> str:
    """Images held on board and not yet sent home, megabytes (with a data budget)."""
    return f"{STORAGE}/{rover}"


def track(rover: str, name: str) -> str:
    return f"{TRACKS}/{rover}/{name}"


def alerts(rover: str) -> str:
    return f"{ALERTS}/{rover}"


def events(rover: str) -> str:
    return f"{EVENTS}/{rover}"
