"""Model inputs of a panoramic step shared by the backbones that read the exact neighbour
directions (Speaker-Follower, EnvDrop): they differ only in where STOP goes and how the angle
features are laid out (``shared/docs/agents.md`` §5)."""

from __future__ import annotations

import torch

from fgr2r.sim.actions import NUM_VIEWS, Candidates, StopLayout, panorama_angles


def candidate_and_panorama_inputs(obs, features, layout: StopLayout, angle_layout: str,
                                  repeat: int) -> tuple[Candidates, torch.Tensor, torch.Tensor]:
    """-> (candidates with STOP, u (B, A, D + 4 repeat), panorama (B, 36, D + 4 repeat)).

    A candidate's input is the feature of the view nearest the neighbour followed by the angles
    of the neighbour's exact direction (heading relative to the agent, elevation relative to
    the horizon; zeros for STOP and padding, as their features); a panorama view's input is its
    feature followed by the angles of its centre (heading relative to the agent, elevation
    absolute). Angles in radians.
    """
    cands = layout.arrange(obs)
    device = features.device
    u = features.views_with_angles(torch.from_numpy(cands.viewpoint).to(device), torch.from_numpy(cands.view).to(device),
                                   cands.heading, cands.elevation, angle_layout, repeat)
    pano_h, pano_e = panorama_angles(obs.heading)  # (B, 36)
    vp = torch.from_numpy(obs.viewpoint).to(device)
    b = len(obs.viewpoint)
    pano = features.views_with_angles(vp[:, None].expand(b, NUM_VIEWS),
                                      torch.arange(NUM_VIEWS, device=device)[None, :].expand(b, NUM_VIEWS),
                                      pano_h, pano_e, angle_layout, repeat)
    return cands, u, pano
