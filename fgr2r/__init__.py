"""fgr2r: sub-instruction aware Vision-and-Language Navigation over precomputed panoramic features.

Layout: ``text`` (tokeniser, chunker, aligner), ``data`` (navigation graphs, episodes, feature
stores), ``sim`` (batched graph simulator), ``models``/``agents`` (backbones and the
sub-instruction module), ``train``, ``eval`` (metrics, scoring), ``viz`` (pictures).
Data flows one way: data -> sim -> agents -> train / eval.
"""

__version__ = "0.1.0"
