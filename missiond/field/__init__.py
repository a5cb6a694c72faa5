"""Environmental fields the boat maps: a seeded synthetic field and real rasters (Swan River bathymetry).

Both sample a scalar value at local-frame positions in metres; NaN means no water there (land or outside).
"""

from missiond.field.builder import as_bounds, build_field
from missiond.field.raster import RasterField, load_raster
from missiond.field.synthetic import SyntheticField, SyntheticFieldOptions
from missiond.field.types import ScalarField

__all__ = [
    "RasterField",
    "ScalarField",
    "SyntheticField",
    "SyntheticFieldOptions",
    "as_bounds",
    "build_field",
    "load_raster",
]
