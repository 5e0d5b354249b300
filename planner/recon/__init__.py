"""The predictor of reconstruction: will a plan's images build one good 3D model?

Structure from motion matches two images when they show enough of the same wall from
viewpoints and under light similar enough; images build one model only where enough matches
join them (many moderate pairs can, one weak pair cannot), and a patch is reconstructed where
images of that model see it in stereo.

- :mod:`~planner.recon.footprint`: each image's footprint on the prior (built with the instance);
- :mod:`~planner.recon.table`: the per-instance arrays (one entry per image and patch);
- :mod:`~planner.recon.pairs`: the match rule of two images and the stereo a pair gives a patch;
- :mod:`~planner.recon.graph`: the groups enough matches join (the models);
- :mod:`~planner.recon.predict`: the prediction from scratch, :mod:`~planner.recon.score` the
  model objective's score, :mod:`~planner.recon.scorer` the same incrementally (the solvers');
- :mod:`~planner.recon.params`: the parameters (a file), :mod:`~planner.recon.calibrate` their fit.
"""

import importlib
from typing import Any

#: Public names, imported on first use: the scorer loads numba, which the pipeline's
#: ``footprint`` stage (run by every prepare) does not need.
_PUBLIC = {"ReconParams": "params", "Prediction": "predict", "predict": "predict",
           "ModelScore": "score", "score_model": "score", "ModelScorer": "scorer"}

__all__ = sorted(_PUBLIC)


def __getattr__(name: str) -> Any:
    if name not in _PUBLIC:
        raise AttributeError(f"module 'planner.recon' has no attribute {name!r}")
    return getattr(importlib.import_module(f"planner.recon.{_PUBLIC[name]}"), name)
