"""Units of uploaded values: recognise a unit, convert it to the canonical one of its quantity.

Each known unit belongs to one quantity and converts to that quantity's canonical unit
by ``canonical = value * factor + offset`` (°F -> °C, klx -> lx, cm -> m ...). Units that
are not listed are never guessed: a well-known variable (temperature, light ...) refuses
them, any other variable keeps one as a quantity of its own, unconverted (:func:`own_unit`). Quantities that are not convertible
into one another (illuminance in lx and photon flux in µmol m⁻² s⁻¹ depend on the lamp's
spectrum) stay apart: a variable must keep one quantity throughout an upload.
"""

from __future__ import annotations

import re
from dataclasses import dataclass


@dataclass(frozen=True)
class Unit:
    quantity: str  #: e.g. "temperature", "illuminance"
    canonical: str  #: the unit values are converted to
    factor: float = 1.0
    offset: float = 0.0

    def convert(self, value: float) -> float:
        return value * self.factor + self.offset


def _units() -> dict[str, Unit]:
    table: dict[str, Unit] = {}

    def add(quantity: str, canonical: str, names: tuple[str, ...], factor: float = 1.0, offset: float = 0.0):
        for name in names:
            table[_key(name)] = Unit(quantity, canonical, factor, offset)

    add("temperature", "°C", ("°C", "degC", "C", "celsius", "deg C", "ºC"))
    add("temperature", "°C", ("°F", "degF", "F", "fahrenheit", "deg F", "ºF"), 5.0 / 9.0, -32.0 * 5.0 / 9.0)
    add("temperature", "°C", ("K", "kelvin"), 1.0, -273.15)
    add("fraction", "%", ("%", "percent", "%RH", "RH%", "% RH", "pct"))
    add("fraction", "%", ("1", "fraction", "ratio"), 100.0)
    add("illuminance", "lx", ("lx", "lux"))
    add("illuminance", "lx", ("klx", "klux", "kilolux"), 1000.0)
    add("illuminance", "lx", ("fc", "footcandle", "foot-candle"), 10.763910417)
    add("photon_flux", "µmol m⁻² s⁻¹", ("µmol/m²/s", "umol/m2/s", "µmol m-2 s-1", "umol m-2 s-1", "µmol/m2/s",
                                         "umol/m^2/s", "µmol m⁻² s⁻¹", "ppfd", "umol"))
    add("irradiance", "W m⁻²", ("W/m²", "W/m2", "W m-2", "W/m^2", "W m⁻²"))
    add("concentration", "ppm", ("ppm", "µmol/mol", "umol/mol"))
    add("pressure", "kPa", ("kPa",))
    add("pressure", "kPa", ("hPa", "mbar"), 0.1)
    add("pressure", "kPa", ("Pa",), 0.001)
    add("speed", "m s⁻¹", ("m/s", "m s-1", "m s⁻¹"))
    add("speed", "m s⁻¹", ("km/h",), 1.0 / 3.6)
    add("conductivity", "mS cm⁻¹", ("mS/cm", "dS/m", "mS cm-1"))
    add("conductivity", "mS cm⁻¹", ("µS/cm", "uS/cm", "uS cm-1"), 0.001)
    add("ph", "pH", ("pH",))
    add("length", "m", ("m", "metre", "meter"))
    add("length", "m", ("cm",), 0.01)
    add("length", "m", ("mm",), 0.001)
    add("area", "m²", ("m²", "m2", "m^2"))
    add("area", "m²", ("cm²", "cm2", "cm^2"), 1e-4)
    add("area", "m²", ("mm²", "mm2", "mm^2"), 1e-6)
    add("volume", "m³", ("m³", "m3", "m^3"))
    add("volume", "m³", ("cm³", "cm3", "cm^3", "mL", "ml"), 1e-6)
    add("volume", "m³", ("L", "l", "litre", "liter", "dm3", "dm³"), 1e-3)
    add("mass", "kg", ("kg",))
    add("mass", "kg", ("g",), 1e-3)
    add("count", "count", ("count", "n", "#"))
    add("angle", "deg", ("deg", "°", "degree", "degrees"))
    add("angle", "deg", ("rad",), 57.29577951308232)
    add("time", "h", ("h", "hour", "hours"))
    add("dimensionless", "1", ("-",))
    return table


def _key(name: str) -> str:
    return re.sub(r"\s+", " ", name.strip()).replace("μ", "µ").lower() if name.strip() not in ("K", "F", "C", "L", "l") \
        else name.strip()


UNITS: dict[str, Unit] = _units()

#: The quantity a well-known environmental variable must have (any other variable may have any known unit).
VARIABLE_QUANTITIES: dict[str, tuple[str, ...]] = {
    "temperature": ("temperature",),
    "air_temperature": ("temperature",),
    "soil_temperature": ("temperature",),
    "humidity": ("fraction",),
    "relative_humidity": ("fraction",),
    "light": ("illuminance", "photon_flux", "irradiance"),
    "co2": ("concentration",),
    "vpd": ("pressure",),
}

#: Plausible ranges (canonical unit) of some quantities: a value outside is a typing or sensor error.
PLAUSIBLE: dict[str, tuple[float, float]] = {
    "temperature": (-60.0, 70.0),
    "fraction": (0.0, 100.0),
    "illuminance": (0.0, 200_000.0),
    "photon_flux": (0.0, 3_000.0),
    "irradiance": (0.0, 1_500.0),
    "concentration": (0.0, 50_000.0),
}


def lookup(unit: str) -> Unit:
    """The :class:`Unit` named ``unit``; ``ValueError`` (with the reason) if it is unknown."""
    found = UNITS.get(_key(str(unit))) if str(unit).strip() else None
    if found is None:
        raise ValueError(f"unknown unit {unit!r}")
    return found


#: Longest unit text kept as it is (the store's unit column holds 32 characters).
MAX_UNIT_LENGTH = 32
#: Prefix of the quantity of a unit outside :data:`UNITS`: its own quantity, named by its text.
OWN_QUANTITY = "unit:"


def own_unit(unit: str) -> Unit:
    """A unit not in :data:`UNITS` (``m³/m³``, ``min``) as a quantity of its own: no conversion, and it
    compares equal only to the same text (whitespace collapsed), so two readings of a variable in
    ``min`` and ``h`` stay apart instead of being mixed. ``ValueError`` unless the text is short
    (:data:`MAX_UNIT_LENGTH`) and printable without brackets (a column name ``x[a[b]]`` is a typo)."""
    text = re.sub(r"\s+", " ", str(unit).strip()).replace("μ", "µ")
    if not text:
        raise ValueError("no unit given")
    if len(text) > MAX_UNIT_LENGTH:
        raise ValueError(f"unit {text[:MAX_UNIT_LENGTH]!r}... is longer than {MAX_UNIT_LENGTH} characters")
    if not text.isprintable() or any(c in text for c in "[](){}\"'"):
        raise ValueError(f"unit {text!r} must be printable text without brackets or quotes")
    return Unit(OWN_QUANTITY + text, text)


def normalise(value: float, unit: str, variable: str | None = None) -> tuple[float, Unit]:
    """``value`` in ``unit`` -> ``(value in the canonical unit, Unit)``; ``ValueError`` explains a refusal.

    A well-known ``variable`` (:data:`VARIABLE_QUANTITIES`) refuses a unit of another
    quantity (an unknown one included), and a value outside :data:`PLAUSIBLE` is refused
    too. Any other variable may come in a unit of :data:`UNITS` or in one of its own
    (:func:`own_unit`: kept as given, unconverted), as "any other named variable with its
    unit" asks.
    """
    allowed = VARIABLE_QUANTITIES.get((variable or "").lower())
    try:
        u = lookup(unit)
    except ValueError:
        if allowed is not None:
            raise
        u = own_unit(unit)
    if allowed is not None and u.quantity not in allowed:
        raise ValueError(f"{variable} cannot be in {unit!r} (a unit of {u.quantity})")
    converted = u.convert(float(value))
    low, high = PLAUSIBLE.get(u.quantity, (-float("inf"), float("inf")))
    if not low <= converted <= high:
        raise ValueError(f"{variable or 'value'} {value} {unit} is outside the plausible range "
                         f"{low:g} to {high:g} {u.canonical}")
    return converted, u
