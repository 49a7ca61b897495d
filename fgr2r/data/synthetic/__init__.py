"""A synthetic world in the real file formats: small houses, paths and instructions.

``python -m fgr2r.train agent=selfmonitor subinstr=true`` must run on a fresh machine without
the 4 GB of real data, and every test needs a fast, deterministic world where the right answer
is known.
This package writes one, in exactly the formats of the real data, so the same loaders, feature
builder and simulator read it:

- :mod:`.catalog`: room kinds and their objects (names from the real object vocabulary);
- :mod:`.house`: floor plans with doors, open-plan rooms and stairs; viewpoints ~2 m apart;
  the navigation (``unobstructed``) and ``visible`` graphs;
- :mod:`.views`: object boxes in the 36 views of each panorama (``visible_pos``, ``bbox2d``);
- :mod:`.grammar` and :mod:`.instructions`: sub-instructions from a grammar over the path, with
  their sub-paths exact by construction;
- :mod:`.world`: path sampling, the splits, and the files.

Entry points: :func:`generate_world` (write a data root anywhere), :func:`synthetic_data_root`
(the cached root for a seed, generated on first use) and ``python -m fgr2r.synthetic``.
"""

from fgr2r.data.synthetic.world import (
    GENERATOR_VERSION,
    WorldSizes,
    generate_world,
    sub_instruction_stats,
    synthetic_data_root,
)

__all__ = ["GENERATOR_VERSION", "WorldSizes", "generate_world", "sub_instruction_stats", "synthetic_data_root"]
