"""Campaigns: many plans, missions and reconstructions of one scenario's variations, on a
local process pool or on Ray, into one table (docs/guide/campaigns.md).

``spec`` reads the campaign file, ``sampling`` makes its points, ``runspec`` turns each into a
hashed run spec, ``execute`` runs one, ``engines`` run many, ``store`` keeps the output
folder, ``table`` writes the results, ``progress`` counts, ``driver`` ties them together.
"""

from services.campaign.driver import CampaignResult, plan_specs, run_campaign
from services.campaign.engines import Engine, LocalEngine, RayEngine, make_engine
from services.campaign.execute import RunOutcome, execute
from services.campaign.figures import FIGURES, WALL_TIME_FIGURES
from services.campaign.progress import Progress
from services.campaign.runspec import RunSpec, build_specs
from services.campaign.sampling import points
from services.campaign.spec import Campaign, CampaignError, load_campaign
from services.campaign.store import CampaignStore, read_meta
from services.campaign.table import comparable, read_table, write_table

__all__ = [
    "FIGURES", "WALL_TIME_FIGURES", "Campaign", "CampaignError", "CampaignResult",
    "CampaignStore", "Engine", "LocalEngine", "Progress", "RayEngine", "RunOutcome", "RunSpec",
    "build_specs", "comparable", "execute", "load_campaign", "make_engine", "plan_specs",
    "points", "read_meta", "read_table", "run_campaign", "write_table",
]
