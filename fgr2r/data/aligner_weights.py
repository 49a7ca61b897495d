"""The sub-path aligner's weights: :class:`AlignerWeights`, their fit on val_seen
(:func:`fit_weights`, a linear-chain CRF over end indices) and the shipped table
(:data:`DEFAULT_WEIGHT_TABLE`, :func:`default_weights`)."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fgr2r.data.aligner_decode import SubPath
from fgr2r.data.aligner_scores import CUES, MEASURES, PRIORS, AlignmentProblem


# ------------------------------------------------------------------------------------ weights
@dataclass(frozen=True)
class AlignerWeights:
    """``cue_measure`` (len(CUES), len(MEASURES)) and ``prior`` (len(PRIORS),) of the score."""

    cue_measure: np.ndarray
    prior: np.ndarray

    def __post_init__(self):
        if self.cue_measure.shape != (len(CUES), len(MEASURES)) or self.prior.shape != (len(PRIORS),):
            raise ValueError(f"weights must be {(len(CUES), len(MEASURES))} and {(len(PRIORS),)}, got "
                             f"{self.cue_measure.shape} and {self.prior.shape}")

    @classmethod
    def zeros(cls) -> AlignerWeights:
        return cls(np.zeros((len(CUES), len(MEASURES))), np.zeros(len(PRIORS)))

    @classmethod
    def from_dict(cls, table: dict) -> AlignerWeights:
        """From ``{"cue*measure": w, ..., "prior:name": w}`` (missing entries are 0)."""
        w = cls.zeros()
        cm, pr = w.cue_measure.copy(), w.prior.copy()
        for key, value in table.items():
            if key.startswith("prior:"):
                pr[PRIORS.index(key[6:])] = value
            else:
                c, m = key.split("*")
                cm[CUES.index(c), MEASURES.index(m)] = value
        return cls(cm, pr)

    def to_dict(self, digits: int = 3) -> dict[str, float]:
        """Non-zero weights as ``{"cue*measure": w, "prior:name": w}``, rounded."""
        out = {f"{c}*{m}": round(float(self.cue_measure[a, b]), digits)
               for a, c in enumerate(CUES) for b, m in enumerate(MEASURES)}
        out.update({f"prior:{p}": round(float(self.prior[k]), digits) for k, p in enumerate(PRIORS)})
        return {k: v for k, v in out.items() if v != 0.0}

    def fingerprint(self) -> str:
        return hashlib.sha1(json.dumps(self.to_dict(6), sort_keys=True).encode()).hexdigest()[:12]


# ------------------------------------------------------------------------------------ fitting
def fit_weights(problems: Sequence[AlignmentProblem], references: Sequence[Sequence[SubPath]],
                l2: float = 1e-2, max_iter: int = 300) -> AlignerWeights:
    """Fit the CRF weights by penalised maximum likelihood (L-BFGS, torch on the CPU):
    ``mean_k [log Z_k - score_k(reference_k)] + l2 * |w|^2``. Only ever fit on val_seen."""
    import torch

    N = len(problems)
    nm = max(p.shape[0] for p in problems)
    pm = max(p.shape[1] for p in problems)
    C, M, R = len(CUES), len(MEASURES), len(PRIORS)
    cues = np.zeros((N, nm, C), np.float32)
    meas = np.zeros((N, nm, pm, pm, M), np.float32)
    pri = np.zeros((N, nm, pm, pm, R), np.float32)
    valid = np.zeros((N, nm, pm, pm), bool)
    gold = np.zeros((N, nm, pm, pm), np.float32)
    n_sub = np.zeros(N, np.int64)
    last = np.zeros(N, np.int64)
    for k, (prob, ref) in enumerate(zip(problems, references)):
        n, p = prob.shape
        cues[k, :n], meas[k, :n, :p, :p], pri[k, :n, :p, :p] = prob.cues, prob.measures, prob.priors
        valid[k, :n, :p, :p] = np.triu(np.ones((p, p), bool))
        for i, (s, e) in enumerate(ref):
            gold[k, i, s, e] = 1.0
        n_sub[k], last[k] = n, p - 1
    cues_t, meas_t, pri_t = map(torch.from_numpy, (cues, meas, pri))
    valid_t, gold_t = torch.from_numpy(valid), torch.from_numpy(gold)
    active = [torch.from_numpy(n_sub > i)[:, None] for i in range(nm)]
    w = torch.zeros(C * M + R, dtype=torch.float32, requires_grad=True)

    def loss():
        wc, wp = w[: C * M].view(C, M), w[C * M:]
        proj = torch.einsum("nic,cm->nim", cues_t, wc)
        sc = torch.einsum("nisem,nim->nise", meas_t, proj) + pri_t @ wp
        sc = sc.masked_fill(~valid_t, -1e9)
        alpha = sc[:, 0, 0, :]
        for i in range(1, nm):
            alpha = torch.where(active[i], torch.logsumexp(alpha[:, :, None] + sc[:, i], dim=1), alpha)
        log_z = alpha[torch.arange(N), torch.from_numpy(last)]
        return (log_z - (sc * gold_t).sum((1, 2, 3))).mean() + l2 * (w**2).sum()

    opt = torch.optim.LBFGS([w], max_iter=max_iter, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        value = loss()
        value.backward()
        return value

    opt.step(closure)
    flat = w.detach().double().numpy()
    return AlignerWeights(flat[: C * M].reshape(C, M), flat[C * M:])


# Fitted on val_seen (1,020 instructions) with fit_weights(l2=1e-2); regenerate with
# ``python benchmarks/aligner_agreement.py --fit`` and paste the printed table here.
DEFAULT_WEIGHT_TABLE: dict[str, float] = {
    # bias
    "bias*left_start": 0.082, "bias*right_start": 0.15, "bias*left_inside": -0.15,
    "bias*right_inside": -0.193, "bias*left_end": 0.082, "bias*right_end": 0.15,
    "bias*around_start": -0.172, "bias*climb": -0.024, "bias*climb_signed": 0.006,
    "bias*climb_next": -0.065, "bias*edges_0": -0.397, "bias*edges_1": 0.547,
    "bias*edges_2": 0.023, "bias*edges_3": -0.143, "bias*edges_4": -0.022,
    "bias*edges_5": 0.027, "bias*edges_6": -0.035, "bias*object_end": 0.099,
    "bias*object_start": -0.117, "bias*object_inside": 0.097, "bias*object_after": -0.042,
    "bias*object_before": -0.055,
    # left
    "left*left_start": 0.543, "left*right_start": -0.476, "left*left_inside": 0.061,
    "left*right_inside": 0.054, "left*left_end": 0.16, "left*right_end": -0.193,
    "left*around_start": -0.073, "left*climb": -0.051, "left*climb_share": -0.211,
    "left*climb_signed": 0.165, "left*climb_next": 0.005, "left*edges_0": 0.239,
    "left*edges_1": 0.032, "left*edges_2": -0.072, "left*edges_3": -0.013,
    "left*edges_4": -0.114, "left*edges_5": -0.076, "left*edges_6": 0.004,
    "left*length_share": -0.111, "left*object_end": 0.054, "left*object_start": -0.127,
    "left*object_inside": 0.115, "left*object_after": -0.113, "left*object_before": -0.001,
    # right
    "right*left_start": -0.233, "right*right_start": 0.297, "right*left_inside": -0.101,
    "right*right_inside": -0.033, "right*left_end": -0.014, "right*right_end": 0.281,
    "right*around_start": -0.174, "right*climb": 0.071, "right*climb_share": 0.018,
    "right*climb_signed": 0.01, "right*climb_next": -0.09, "right*edges_0": 0.207,
    "right*edges_1": -0.013, "right*edges_2": 0.026, "right*edges_3": -0.203,
    "right*edges_4": -0.075, "right*edges_5": 0.01, "right*edges_6": 0.047,
    "right*length_share": 0.019, "right*object_end": 0.001, "right*object_start": 0.183,
    "right*object_inside": -0.05, "right*object_after": 0.077, "right*object_before": -0.026,
    # around
    "around*left_start": -0.067, "around*right_start": -0.084, "around*left_inside": 0.012,
    "around*right_inside": 0.104, "around*left_end": -0.15, "around*right_end": -0.014,
    "around*around_start": -0.048, "around*climb": 0.103, "around*climb_share": 0.047,
    "around*climb_signed": -0.108, "around*climb_next": -0.077, "around*edges_0": -0.141,
    "around*edges_1": -0.055, "around*edges_2": 0.114, "around*edges_3": 0.123,
    "around*edges_4": 0.006, "around*edges_5": -0.056, "around*edges_6": 0.009,
    "around*length_share": 0.066, "around*object_end": -0.008, "around*object_start": 0.015,
    "around*object_inside": -0.026, "around*object_after": 0.04, "around*object_before": -0.014,
    # turn
    "turn*left_start": 0.315, "turn*right_start": 0.136, "turn*left_inside": -0.047,
    "turn*right_inside": -0.028, "turn*left_end": 0.161, "turn*right_end": 0.192,
    "turn*around_start": -0.202, "turn*climb": 0.14, "turn*climb_share": -0.028,
    "turn*climb_signed": -0.127, "turn*climb_next": -0.086, "turn*edges_0": 0.279,
    "turn*edges_1": -0.089, "turn*edges_2": -0.016, "turn*edges_3": 0.013,
    "turn*edges_4": -0.046, "turn*edges_5": -0.114, "turn*edges_6": -0.027,
    "turn*length_share": -0.063, "turn*object_end": 0.043, "turn*object_start": -0.181,
    "turn*object_inside": -0.065, "turn*object_after": 0.087, "turn*object_before": -0.023,
    # straight
    "straight*left_start": -0.004, "straight*right_start": -0.129, "straight*left_inside": -0.058,
    "straight*right_inside": 0.002, "straight*left_end": 0.119, "straight*right_end": -0.014,
    "straight*around_start": 0.028, "straight*climb": -0.146, "straight*climb_share": -0.031,
    "straight*climb_signed": 0.004, "straight*climb_next": 0.17, "straight*edges_0": -0.366,
    "straight*edges_1": 0.047, "straight*edges_2": 0.099, "straight*edges_3": 0.123,
    "straight*edges_4": 0.048, "straight*edges_5": 0.097, "straight*edges_6": -0.048,
    "straight*length_share": 0.154, "straight*object_end": 0.174, "straight*object_start": -0.015,
    "straight*object_inside": -0.005, "straight*object_after": 0.12, "straight*object_before": -0.115,
    # stair
    "stair*left_start": 0.38, "stair*right_start": -0.076, "stair*left_inside": -0.021,
    "stair*right_inside": -0.097, "stair*left_end": -0.032, "stair*right_end": -0.146,
    "stair*around_start": 0.015, "stair*climb": 0.321, "stair*climb_share": 0.319,
    "stair*climb_signed": 0.193, "stair*climb_next": -0.039, "stair*edges_0": -0.09,
    "stair*edges_1": 0.097, "stair*edges_2": 0.199, "stair*edges_3": -0.054,
    "stair*edges_4": -0.19, "stair*edges_5": 0.017, "stair*edges_6": 0.021,
    "stair*length_share": -0.085, "stair*object_end": 0.013, "stair*object_start": 0.083,
    "stair*object_inside": 0.016, "stair*object_after": 0.046, "stair*object_before": -0.061,
    # up
    "up*left_start": -0.047, "up*right_start": -0.011, "up*left_inside": -0.086,
    "up*right_inside": -0.042, "up*left_end": -0.032, "up*right_end": -0.013,
    "up*around_start": -0.054, "up*climb": -0.024, "up*climb_share": 0.04,
    "up*climb_signed": 0.159, "up*climb_next": -0.142, "up*edges_0": 0.039,
    "up*edges_1": 0.025, "up*edges_2": 0.181, "up*edges_3": -0.012,
    "up*edges_4": -0.135, "up*edges_5": -0.099, "up*edges_6": 0.002,
    "up*length_share": -0.158, "up*object_end": 0.009, "up*object_start": -0.091,
    "up*object_inside": -0.042, "up*object_after": 0.012, "up*object_before": 0.031,
    # down
    "down*left_start": 0.141, "down*right_start": 0.144, "down*left_inside": 0.004,
    "down*right_inside": -0.013, "down*left_end": 0.186, "down*right_end": -0.205,
    "down*around_start": 0.038, "down*climb": 0.027, "down*climb_share": 0.053,
    "down*climb_signed": -0.037, "down*climb_next": 0.088, "down*edges_0": -0.216,
    "down*edges_1": -0.265, "down*edges_2": 0.066, "down*edges_3": 0.197,
    "down*edges_4": 0.176, "down*edges_5": -0.023, "down*edges_6": 0.064,
    "down*length_share": 0.324, "down*object_end": 0.122, "down*object_start": 0.077,
    "down*object_inside": 0.017, "down*object_after": -0.062, "down*object_before": 0.045,
    # stop
    "stop*left_start": 0.034, "stop*right_start": -0.224, "stop*left_inside": -0.059,
    "stop*right_inside": 0.004, "stop*left_end": -0.149, "stop*right_end": -0.041,
    "stop*around_start": -0.027, "stop*climb": -0.19, "stop*climb_share": 0.023,
    "stop*climb_signed": -0.059, "stop*climb_next": 0.006, "stop*edges_0": 0.627,
    "stop*edges_1": 0.09, "stop*edges_2": -0.246, "stop*edges_3": -0.283,
    "stop*edges_4": -0.129, "stop*edges_5": -0.039, "stop*edges_6": -0.02,
    "stop*length_share": -0.387, "stop*object_end": 0.004, "stop*object_start": -0.022,
    "stop*object_inside": 0.003, "stop*object_after": -0.01, "stop*object_before": 0.007,
    # exit
    "exit*left_start": 0.013, "exit*right_start": 0.046, "exit*left_inside": 0.081,
    "exit*right_inside": 0.143, "exit*left_end": -0.119, "exit*right_end": -0.201,
    "exit*around_start": 0.045, "exit*climb": -0.094, "exit*climb_share": -0.014,
    "exit*climb_signed": -0.021, "exit*climb_next": -0.066, "exit*edges_0": -0.22,
    "exit*edges_1": 0.001, "exit*edges_2": 0.094, "exit*edges_3": 0.01,
    "exit*edges_4": 0.102, "exit*edges_5": -0.042, "exit*edges_6": 0.056,
    "exit*length_share": 0.09, "exit*object_end": -0.227, "exit*object_start": -0.096,
    "exit*object_inside": 0.005, "exit*object_after": -0.076, "exit*object_before": 0.071,
    # enter
    "enter*left_start": 0.072, "enter*right_start": 0.102, "enter*left_inside": -0.052,
    "enter*right_inside": 0.06, "enter*left_end": 0.007, "enter*right_end": 0.071,
    "enter*around_start": -0.006, "enter*climb": 0.052, "enter*climb_share": -0.124,
    "enter*climb_signed": 0.054, "enter*climb_next": -0.028, "enter*edges_0": -0.231,
    "enter*edges_1": 0.105, "enter*edges_2": 0.024, "enter*edges_3": 0.02,
    "enter*edges_4": -0.071, "enter*edges_5": 0.197, "enter*edges_6": -0.044,
    "enter*length_share": 0.07, "enter*object_end": 0.067, "enter*object_start": -0.003,
    "enter*object_inside": 0.036, "enter*object_after": -0.074, "enter*object_before": 0.038,
    # past
    "past*left_start": -0.033, "past*right_start": 0.02, "past*left_inside": -0.087,
    "past*right_inside": -0.021, "past*left_end": -0.108, "past*right_end": 0.101,
    "past*around_start": -0.021, "past*climb": -0.046, "past*climb_share": 0.018,
    "past*climb_signed": 0.031, "past*climb_next": 0.047, "past*edges_0": -0.319,
    "past*edges_1": -0.014, "past*edges_2": 0.247, "past*edges_3": 0.031,
    "past*edges_4": 0.175, "past*edges_5": -0.072, "past*edges_6": -0.048,
    "past*length_share": 0.24, "past*object_end": 0.151, "past*object_start": -0.03,
    "past*object_inside": 0.189, "past*object_after": -0.227, "past*object_before": 0.038,
    # first
    "first*left_inside": 0.032, "first*right_inside": -0.144, "first*left_end": 0.145,
    "first*right_end": 0.095, "first*climb": 0.14, "first*climb_share": 0.086,
    "first*climb_signed": -0.061, "first*climb_next": -0.03, "first*edges_0": -0.283,
    "first*edges_1": 0.051, "first*edges_2": 0.108, "first*edges_3": 0.002,
    "first*edges_4": 0.028, "first*edges_5": 0.072, "first*edges_6": 0.023,
    "first*length_share": 0.112, "first*object_end": 0.02, "first*object_inside": 0.057,
    "first*object_after": -0.057,
    # last
    "last*left_start": -0.117, "last*right_start": -0.069, "last*left_inside": -0.023,
    "last*right_inside": -0.006, "last*around_start": -0.045, "last*climb": -0.099,
    "last*climb_share": 0.048, "last*climb_signed": -0.068, "last*edges_0": 0.534,
    "last*edges_1": 0.04, "last*edges_2": -0.278, "last*edges_3": -0.286,
    "last*edges_4": -0.041, "last*edges_5": 0.058, "last*edges_6": -0.028,
    "last*length_share": -0.26, "last*object_start": 0.021, "last*object_inside": 0.008,
    "last*object_before": -0.008,
    # middle
    "middle*left_start": 0.199, "middle*right_start": 0.219, "middle*left_inside": -0.16,
    "middle*right_inside": -0.043, "middle*left_end": -0.063, "middle*right_end": 0.055,
    "middle*around_start": -0.127, "middle*climb": -0.065, "middle*climb_share": -0.134,
    "middle*climb_signed": 0.135, "middle*climb_next": -0.036, "middle*edges_0": -0.647,
    "middle*edges_1": 0.456, "middle*edges_2": 0.193, "middle*edges_3": 0.141,
    "middle*edges_4": -0.009, "middle*edges_5": -0.103, "middle*edges_6": -0.03,
    "middle*length_share": 0.148, "middle*object_end": 0.08, "middle*object_start": -0.138,
    "middle*object_inside": 0.033, "middle*object_after": 0.015, "middle*object_before": -0.048,
    # words
    "words*left_start": -0.133, "words*right_start": -0.13, "words*left_inside": 0.037,
    "words*right_inside": -0.094, "words*left_end": -0.04, "words*right_end": 0.175,
    "words*around_start": -0.041, "words*climb": -0.158, "words*climb_share": -0.021,
    "words*climb_signed": 0.18, "words*climb_next": 0.041, "words*edges_0": -0.345,
    "words*edges_1": 0.174, "words*edges_2": 0.152, "words*edges_3": 0.179,
    "words*edges_4": -0.116, "words*edges_5": -0.072, "words*edges_6": 0.028,
    "words*length_share": 0.125, "words*object_end": -0.004, "words*object_start": 0.057,
    "words*object_inside": -0.107, "words*object_after": 0.085, "words*object_before": 0.021,
    # prior
    "prior:end_dev_abs": -0.111, "prior:end_dev_sq": -0.07, "prior:start_dev_abs": -0.111,
    "prior:end_dev": 0.162,
}


def default_weights() -> AlignerWeights:
    return AlignerWeights.from_dict(DEFAULT_WEIGHT_TABLE)
