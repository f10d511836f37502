"""ofdpath: 5-axis finishing toolpaths on triangular meshes.

The folders are the pipeline, and data flows one way through frozen stage products::

    surface/   read, intake, curvature, harmonic flattening, point location
    field/     optimal feed directions, orientation field, moments, detection map, regions
                   -> plan.products.Analysis
    paths/     grids, track strategies, baselines, iso-scallop rings, regions, rest passes
                   -> paths.toolpath.Toolpath
    machine/   tool axis, cutter location, kinematics, G-code, machining time
    check/     the cut simulated along the program
                   -> plan.products.Program
    plan/      analyse, realise, settle, the candidate search: ``plan(mesh, config) -> Plan``

``ofdpath.plan.plan`` is the only place where the stages meet; the CLI (``cli.py``,
``commands/``), the report (``report/``) and ``batch.py`` call it and write what it returns.
"""

__version__ = "0.1.0"
