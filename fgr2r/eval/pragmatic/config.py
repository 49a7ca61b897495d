"""The options of pragmatic inference (:class:`PragmaticConfig`, declared in the schema) and the
searches it knows."""

from __future__ import annotations

from fgr2r.conf.schema import SEARCHES, PragmaticConfig

__all__ = ["SEARCHES", "PragmaticConfig"]
