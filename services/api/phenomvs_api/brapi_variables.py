"""The BrAPI observation variables of PhenoMVS: one per trait key of TRAITS.md, as stored in observations.

A variable is BrAPI's (trait, method, scale) triple. Its ``observationVariableDbId`` is the trait key of
the observation rows (``plant_height``, ``internode_lengths``, ``leaves.length``, ``fruit_volume``), so a
BrAPI client and the native ``/series`` routes name the same thing the same way. Definitions follow
TRAITS.md word for word where it gives one; every value is SI (metres, m², m³, degrees).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Variable:
    key: str  # the observation trait key, also the BrAPI observationVariableDbId
    name: str  # human-readable trait name
    abbreviation: str | None
    definition: str  # TRAITS.md definition
    entity: str  # what is measured: plant, main stem, leaf, fruit
    attribute: str  # which property of it
    method: str  # how PhenoMVS measures it
    method_class: str  # Computation (from other traits) / Measurement (from the cloud) / Counting
    formula: str | None
    unit: str  # TRAITS.md unit: m, m², m³, 1, count, deg
    is_list: bool = False  # several values per plant and capture (elements bottom to top, or one per organ)


#: Scale of each unit: (scaleDbId, scaleName, decimal places reported).
SCALES = {
    "m": ("m", "metre", 4), "m²": ("m2", "square metre", 6), "m³": ("m3", "cubic metre", 7),
    "1": ("ratio", "dimensionless ratio", 3), "count": ("count", "count", 0), "deg": ("deg", "degree", 1),
}

_CLOUD = "from the metric, gravity-aligned plant point cloud (ground plane z = 0)"
_STEM = "main-stem skeleton of the plant point cloud, nodes where leaves or side shoots leave it"
_LEAF = "stem/leaf segmentation of the plant point cloud, per leaf attached to the main stem"
_FRUIT = "fruit point cloud (segmented from the plant or scanned alone)"

VARIABLES: tuple[Variable, ...] = (
    Variable("plant_height", "Plant height", "PH", "height of the plant's minimum bounding box: highest plant point "
             "above the ground plane", "plant", "height", f"Highest point above the ground plane, {_CLOUD}",
             "Measurement", None, "m"),
    Variable("plant_width", "Plant width", "PW", "longer side of the minimum-area rectangle that encloses the "
             "plant's projection on the ground plane", "plant", "width",
             f"Minimum-area rectangle of the ground projection, {_CLOUD}", "Measurement", None, "m"),
    Variable("plant_depth", "Plant depth", "PD", "shorter side of that rectangle", "plant", "depth",
             f"Minimum-area rectangle of the ground projection, {_CLOUD}", "Measurement", None, "m"),
    Variable("canopy_area", "Canopy area", "CA", "plant_width * plant_depth", "plant", "canopy area",
             "Product of plant width and depth", "Computation", "plant_width * plant_depth", "m²"),
    Variable("primary_ratio", "Primary ratio", "RP", "plant_height / plant_width", "plant", "height to width ratio",
             "Ratio of plant height to width", "Computation", "plant_height / plant_width", "1"),
    Variable("secondary_ratio", "Secondary ratio", "RS", "plant_height / plant_depth", "plant",
             "height to depth ratio", "Ratio of plant height to depth", "Computation",
             "plant_height / plant_depth", "1"),
    Variable("plant_volume", "Plant volume", "PV", "volume of the convex hull of the plant points", "plant", "volume",
             f"Convex hull volume, {_CLOUD}", "Measurement", None, "m³"),
    Variable("bbox_volume", "Bounding box volume", None, "plant_height * plant_width * plant_depth", "plant",
             "bounding box volume", "Product of plant height, width and depth", "Computation",
             "plant_height * plant_width * plant_depth", "m³"),
    Variable("stem_length", "Stem length", "SL", "sum of all internode lengths of the main stem", "main stem",
             "length", f"Sum of internode lengths, {_STEM}", "Computation", "sum(internode_lengths)", "m"),
    Variable("node_number", "Node number", "NN", "number of nodes on the main stem (a node = a point where a leaf "
             "or side shoot leaves the main stem)", "main stem", "node number", f"Nodes counted on the {_STEM}",
             "Counting", None, "count"),
    Variable("internode_lengths", "Internode length", "IL", "Euclidean distance between each two adjacent nodes of "
             "the main stem, bottom to top (list)", "internode", "length", f"Node-to-node distance, {_STEM}",
             "Measurement", None, "m", True),
    Variable("internode_length_mean", "Mean internode length", None, "mean of internode_lengths", "main stem",
             "mean internode length", "Mean of the internode lengths", "Computation", "mean(internode_lengths)", "m"),
    Variable("stem_diameters", "Stem diameter", None, "main stem diameter at the middle of each internode (list, "
             "bottom to top)", "main stem", "diameter", f"Cross-section diameter at mid-internode, {_STEM}",
             "Measurement", None, "m", True),
    Variable("leaf_number", "Leaf number", "LN", "number of leaves attached to the main stem", "plant", "leaf number",
             f"Leaves counted by the {_LEAF}", "Counting", None, "count"),
    Variable("total_leaf_area", "Total leaf area", None, "sum of leaves[].area", "plant", "leaf area",
             "Sum of the one-sided areas of all leaves", "Computation", "sum(leaves[].area)", "m²"),
    Variable("phyllotaxy_angles", "Phyllotaxy angle", None, "azimuth difference between consecutive leaves (list)",
             "main stem", "phyllotaxy angle", f"Azimuth difference of consecutive leaves, {_LEAF}", "Computation",
             "azimuth(leaf[i+1]) - azimuth(leaf[i])", "deg", True),
    Variable("fruit_count", "Fruit count", None, "fruits found on the plant", "plant", "fruit number",
             "Fruits detected in the plant point cloud", "Counting", None, "count"),
    Variable("leaves.length", "Leaf length", "LL", "sum of Euclidean distances along the leaf's skeleton from the "
             "petiole base (on the main stem) to the leaf tip", "leaf", "length",
             f"Skeleton path length from petiole base to tip, {_LEAF}", "Measurement", None, "m", True),
    Variable("leaves.width", "Leaf width", "LW", "second-largest extent of the leaf's minimum oriented bounding box",
             "leaf", "width", f"Minimum oriented bounding box, {_LEAF}", "Measurement", None, "m", True),
    Variable("leaves.area", "Leaf area", "LA", "one-sided surface area of a triangle mesh fitted to the leaf's points",
             "leaf", "area", f"Area of a mesh fitted to the leaf points, {_LEAF}", "Measurement", None, "m²", True),
    Variable("leaves.insertion_height", "Leaf insertion height", None, "height of the leaf's node above the ground",
             "leaf", "insertion height", f"Height of the leaf's node above the ground plane, {_LEAF}", "Measurement",
             None, "m", True),
    Variable("leaves.inclination", "Leaf inclination", None, "angle between the petiole's first 5 cm and the main "
             "stem axis at its node", "leaf", "inclination", f"Petiole direction against the stem axis, {_LEAF}",
             "Measurement", None, "deg", True),
    Variable("leaves.azimuth", "Leaf azimuth", None, "direction of the petiole's projection on the ground plane",
             "leaf", "azimuth", f"Petiole direction projected on the ground plane, {_LEAF}", "Measurement", None,
             "deg", True),
    Variable("fruit_volume", "Fruit volume", "FV", "volume of the convex hull of the fruit points", "fruit", "volume",
             f"Convex hull volume of the {_FRUIT}", "Measurement", None, "m³"),
    Variable("fruit_area", "Fruit area", "FA", "surface area of a closed mesh fitted to the fruit points", "fruit",
             "surface area", f"Area of a closed mesh fitted to the {_FRUIT}", "Measurement", None, "m²"),
    Variable("vertical_diameter", "Fruit vertical diameter", "VD", "extent along the fruit's vertical axis (pedicle "
             "to blossom end)", "fruit", "vertical diameter", f"Extent along the vertical axis of the {_FRUIT}",
             "Measurement", None, "m"),
    Variable("transverse_diameter", "Fruit transverse diameter", "TD", "largest diameter in the plane perpendicular "
             "to the vertical axis", "fruit", "transverse diameter",
             f"Largest diameter across the vertical axis of the {_FRUIT}", "Measurement", None, "m"),
    Variable("fruit_shape_index", "Fruit shape index", "FSI", "vertical_diameter / transverse_diameter", "fruit",
             "shape index", "Ratio of vertical to transverse diameter", "Computation",
             "vertical_diameter / transverse_diameter", "1"),
    Variable("fruits.vertical_diameter", "Fruit vertical diameter (per fruit on the plant)", "VD",
             "extent along the fruit's vertical axis (pedicle to blossom end)", "fruit", "vertical diameter",
             f"Extent along the vertical axis, per fruit found on the plant, {_CLOUD}", "Measurement", None, "m", True),
    Variable("fruits.transverse_diameter", "Fruit transverse diameter (per fruit on the plant)", "TD",
             "largest diameter in the plane perpendicular to the vertical axis", "fruit", "transverse diameter",
             f"Largest diameter across the vertical axis, per fruit found on the plant, {_CLOUD}", "Measurement",
             None, "m", True),
    Variable("fruits.fruit_shape_index", "Fruit shape index (per fruit on the plant)", "FSI",
             "vertical_diameter / transverse_diameter", "fruit", "shape index",
             "Ratio of vertical to transverse diameter, per fruit found on the plant", "Computation",
             "vertical_diameter / transverse_diameter", "1", True),
)
BY_KEY = {v.key: v for v in VARIABLES}


def _dbid(text: str) -> str:
    return text.replace(".", "_").replace(" ", "_")


def brapi_variable(variable: Variable) -> dict:
    """The BrAPI v2 ObservationVariable object of ``variable``."""
    scale_id, scale_name, decimals = SCALES[variable.unit]
    info = {"traitsKey": variable.key, "unit": variable.unit, "values": "list" if variable.is_list else "single"}
    return {
        "observationVariableDbId": variable.key,
        "observationVariableName": variable.key,
        "commonCropName": "Tomato",
        "contextOfUse": ["Greenhouse phenotyping"],
        "language": "en",
        "status": "recommended",
        "synonyms": [variable.name] + ([variable.abbreviation] if variable.abbreviation else []),
        "additionalInfo": info,
        "trait": {
            "traitDbId": _dbid(variable.key),
            "traitName": variable.name,
            "traitDescription": variable.definition,
            "entity": variable.entity,
            "attribute": variable.attribute,
            "traitClass": "Morphological",
            "mainAbbreviation": variable.abbreviation,
            "status": "recommended",
        },
        "method": {
            "methodDbId": f"phenomvs_{_dbid(variable.key)}",
            "methodName": f"PhenoMVS {variable.name.lower()}",
            "description": variable.method,
            "methodClass": variable.method_class,
            "formula": variable.formula,
            "bibliographicalReference": "3DPhenoMVS, Agronomy 2022, 12, 1865 (Table 1); PhenoMVS TRAITS.md",
        },
        "scale": {
            "scaleDbId": scale_id,
            "scaleName": scale_name,
            "units": variable.unit,
            "dataType": "Numerical",
            "decimalPlaces": decimals,
        },
    }


def value_text(value: float, unit: str) -> str:
    """An observation value as BrAPI's string: counts as whole numbers, else the shortest exact float text."""
    if unit == "count" and float(value).is_integer():
        return str(int(value))
    return repr(float(value))
