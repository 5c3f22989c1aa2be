"""Growth and climate around the 3D pipeline (the 3DPhenoMVS study's design).

One concept a module:

- :mod:`~phenomvs.growth.layout` greenhouse rows, spacing, orientation, landmarks; plant codes ``row-column``
- :mod:`~phenomvs.growth.tables` uploads (CSV/JSON) as numbered records; :class:`UploadError` lists every bad one
- :mod:`~phenomvs.growth.units` unit recognition and conversion (°F -> °C, klx -> lx, cm -> m ...)
- :mod:`~phenomvs.growth.readings` environment sensor readings: parse, validate, window, one value per sensor
- :mod:`~phenomvs.growth.interpolate` IDW and ordinary kriging, leave-one-out scores
- :mod:`~phenomvs.growth.maps` a variable over the greenhouse grid for a time window: JSON grid and PNG
- :mod:`~phenomvs.growth.selection` k plants spanning the environmental range (maximin), with reasons
- :mod:`~phenomvs.growth.observations` trait observations (plant, captured_at, trait, value, unit), yields
- :mod:`~phenomvs.growth.curves` growth rates, logistic and Gompertz fits chosen by AICc
- :mod:`~phenomvs.growth.compare` high/low groups, mean curves, Welch / Mann–Whitney, correlations, yields
- :mod:`~phenomvs.growth.figures` growth curves and group means as a PNG
- :mod:`~phenomvs.growth.validate` manual measurements (R², MAPE, MAE, RMSE, Bland–Altman), reference clouds
- :mod:`~phenomvs.growth.synth_climate` a synthetic greenhouse climate and plants that grow with it

Inputs are plain Python and numpy; outputs are dataclasses with ``as_dict()`` or dicts that
``json.dumps`` accepts after :func:`phenomvs.report.to_jsonable`; PNGs are written to a path
and returned as bytes. Nothing here imports the service, the database or HTTP.
"""

from phenomvs.growth.layout import Landmark, Layout, load_layout, parse_code, plant_code
from phenomvs.growth.observations import Observations, parse_observations, parse_yield
from phenomvs.growth.readings import Readings, parse_readings
from phenomvs.growth.tables import UploadError

__all__ = ["Landmark", "Layout", "Observations", "Readings", "UploadError", "load_layout", "parse_code",
           "parse_observations", "parse_readings", "parse_yield", "plant_code"]
