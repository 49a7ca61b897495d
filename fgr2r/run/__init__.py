"""The run layer, below training and evaluation alike: composing and deriving a run's config
(:mod:`~fgr2r.run.config`), its dataset settings (:mod:`~fgr2r.run.datasets`), building the
experiment it trains or evaluates (graph, episodes, features, agent: :mod:`~fgr2r.run.experiment`,
:mod:`~fgr2r.run.features`, :mod:`~fgr2r.run.augment`), and a run's records: its folder
(:mod:`~fgr2r.run.folders`), ``run.json`` (:mod:`~fgr2r.run.info`), ``metrics.jsonl``
(:mod:`~fgr2r.run.logger`), checkpoints (:mod:`~fgr2r.run.checkpoint`,
:mod:`~fgr2r.run.speaker_io`). :mod:`fgr2r.train` and :mod:`fgr2r.eval` both build on it and
neither on the other's internals (training evaluates through :mod:`fgr2r.eval`)."""
