"""``python -m fgr2r.train agent=selfmonitor subinstr=true ...``: a thin Hydra entry around
:func:`fgr2r.train.trainer.train`."""

from __future__ import annotations

import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from fgr2r.conf.help import wants_help
from fgr2r.errors import run_command
from fgr2r.run.config import TRAIN_RULES, hydra_entry


@hydra.main(config_path="pkg://fgr2r.conf", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> None:
    from fgr2r.train.trainer import train

    hc = HydraConfig.get()

    def run() -> None:
        train(cfg, overrides=list(hc.overrides.task))

    code = run_command(run, ValueError)  # bad input or an invalid combination: one line, exit 2
    if code:
        sys.exit(code)


if __name__ == "__main__":
    if wants_help(sys.argv[1:]):  # the documented options, not Hydra's banner (fgr2r.conf.help)
        from fgr2r.conf.help import train_help

        print(train_help(sys.argv[1:]))
        sys.exit(0)
    hydra_entry(main, "train", TRAIN_RULES)
