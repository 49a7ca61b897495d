# Where the data is and how much of it a run reads (options: fgr2r.conf.schema.DataOptions).
defaults:
  - /schema/data@_here_
