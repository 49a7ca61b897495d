"""Model inputs of a panoramic step shared by the backbones that read the exact neighbour
directions (Speaker-Follower, EnvDrop): they differ only in where STOP goes and how the angle
features are laid out (Speaker-Follower's ``tasks/R2R/env.py`` puts STOP first, EnvDrop's
``r2r_src/env.py::make_candidate`` last)."""

from __future__ import annotations

import numpy as np
import torch

from fgr2r.sim.actions import Candidates, StopLayout


def candidate_and_panorama_inputs(obs, features, layout: StopLayout, angle_layout: str,
                                  repeat: int) -> tuple[Candidates, torch.Tensor, torch.Tensor]:
    """-> (candidates with STOP, u (B, A, D + 4 repeat), panorama (B, 36, D + 4 repeat)).

    A candidate's input is the feature of the agent's view nearest the neighbour (a view of the
    panorama where the agent stands) followed by the angles of the neighbour's exact direction
    (heading relative to the agent, elevation relative to the horizon; zeros for STOP and
    padding, as their features); a panorama view's input is its feature followed by the angles
    of its centre (heading relative to the agent, elevation absolute). Angles in radians.
    """
    cands = layout.arrange(obs)
    # the view is one of the agent's own panorama (env.py::make_candidate reads feature[pointId]
    # of the viewpoint the agent stands at), not of the neighbour's; STOP and padding stay -1
    here = np.where(cands.viewpoint >= 0, np.asarray(obs.viewpoint)[:, None], -1)  # (B, A)
    u = features.views_with_angles(here, cands.view, cands.heading, cands.elevation, angle_layout, repeat)
    pano = features.panorama_with_angles(obs.viewpoint, obs.heading, None, angle_layout, repeat)
    return cands, u, pano
