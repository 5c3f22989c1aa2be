"""PhenoMVS: metric 3D plant phenotyping from multi-view photos.

The science modules (``cloud``, ``traits``, ``synth`` ...) take numpy arrays
and files and return results; they never import the services, a database or
HTTP. Units are SI throughout: metres, m², m³, degrees for angles.
"""

__version__ = "0.1.0"
