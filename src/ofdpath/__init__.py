"""ofdpath: 5-axis finishing toolpaths on triangular meshes.

The pipeline (one module per stage, data flows one way)::

    mesh -> curvature -> ofd -> flatten -> field -> moments (detection)
         -> grid -> tracks -> orient -> kinematics -> gcode -> timing -> verify

``pipeline.plan`` is the only place where the stages meet.
"""

__version__ = "0.1.0"
