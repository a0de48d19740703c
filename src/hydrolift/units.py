"""Values with units in configuration files: ``Ps = "210 bar"``, ``V01 = "314.16 cm^3"``.

A configuration value may be a plain number, taken in the SI unit of its field (the
``metadata["unit"]`` of the field in :mod:`hydrolift.params` or
:class:`~hydrolift.controllers.adrac.ADRACGains`), or a string ``"<number> <unit>"``. The
unit is looked up in the table of the field's *dimension*, which is derived from the field's SI
unit string (``"Pa"`` -> pressure, ``"m^3"`` -> volume, ``"rad"`` -> angle ...), and the number
is converted to SI. A field whose SI unit has no dimension in the table (k_t,
``"m^4/(s V sqrt(N))"``) accepts plain numbers and its exact SI unit string only.

Conversions by a decimal factor (bar, cm^3, t, mm ...) are done in decimal arithmetic and
rounded once, so ``"210 bar"`` is exactly ``2.1e7`` and ``"314.16 cm^3"`` is exactly the float
``3.1416e-4``. Angle conversions (deg, rpm) multiply by pi/180 or 2 pi/60 in floating point.

Unit strings are case-sensitive (``MPa`` is not ``mPa``). Spaces, ``*`` or ``·`` separate
factors (``"kg m^2"``, ``"kg*m^2"``, ``"kg·m²"``); powers may be written ``m^3``, ``m3``,
``m**3`` or ``m³``. Every invalid value raises :class:`~hydrolift.errors.ConfigError`
naming the field, the value, and the units accepted.
"""

from __future__ import annotations

import decimal
import math
import re
from dataclasses import dataclass
from decimal import Decimal
from typing import Any, Mapping

from .errors import ConfigError

__all__ = [
    "Dimension",
    "DIMENSIONS",
    "SI_UNIT_DIMENSIONS",
    "dimension_of",
    "accepted_units",
    "normalise_unit",
    "parse_quantity",
    "to_si",
]

_PI_180 = math.pi / 180.0


@dataclass(frozen=True)
class Dimension:
    """A physical dimension: its name, its SI unit, and the units accepted for it.

    ``units`` maps a normalised unit string to its SI factor: a :class:`~decimal.Decimal` for
    an exact decimal factor, a float otherwise (angles).
    """

    name: str
    si_unit: str
    units: Mapping[str, Decimal | float]

    def factor(self, unit: str) -> Decimal | float | None:
        return self.units.get(unit)


def _d(text: str) -> Decimal:
    return Decimal(text)


_LB = _d("0.45359237")  # kg, exact by definition
_IN = _d("0.0254")  # m, exact by definition
_PSI = _LB * _d("9.80665") / (_IN * _IN)  # Pa (lbf/in^2), exact decimal ~6894.757

# The table. Keys of ``units`` are written in normalised form (see normalise_unit).
DIMENSIONS: dict[str, Dimension] = {
    d.name: d
    for d in (
        Dimension("mass", "kg", {"kg": _d("1"), "g": _d("1e-3"), "t": _d("1e3"), "tonne": _d("1e3"), "lb": _LB}),
        Dimension("inertia", "kg m^2", {
            "kg m^2": _d("1"), "t m^2": _d("1e3"), "kg cm^2": _d("1e-4"), "kg mm^2": _d("1e-6"),
            "g cm^2": _d("1e-7"), "N m s^2": _d("1"),
        }),
        Dimension("rotary damping", "N m s/rad", {
            "N m s/rad": _d("1"), "N m s": _d("1"), "kN m s/rad": _d("1e3"), "kN m s": _d("1e3"),
            "N m/(rad/s)": _d("1"), "kN m/(rad/s)": _d("1e3"),
        }),
        Dimension("torque", "N m", {
            "N m": _d("1"), "Nm": _d("1"), "kN m": _d("1e3"), "kNm": _d("1e3"), "MN m": _d("1e6"),
            "N mm": _d("1e-3"), "N cm": _d("1e-2"),
        }),
        Dimension("acceleration", "m/s^2", {"m/s^2": _d("1"), "cm/s^2": _d("1e-2"), "mm/s^2": _d("1e-3")}),
        Dimension("length", "m", {
            "m": _d("1"), "dm": _d("1e-1"), "cm": _d("1e-2"), "mm": _d("1e-3"), "in": _IN, "ft": _d("0.3048"),
        }),
        Dimension("angle", "rad", {"rad": 1.0, "mrad": 1e-3, "deg": _PI_180, "°": _PI_180}),
        Dimension("area", "m^2", {
            "m^2": _d("1"), "dm^2": _d("1e-2"), "cm^2": _d("1e-4"), "mm^2": _d("1e-6"), "in^2": _IN * _IN,
        }),
        Dimension("volume", "m^3", {
            "m^3": _d("1"), "dm^3": _d("1e-3"), "L": _d("1e-3"), "l": _d("1e-3"), "cm^3": _d("1e-6"),
            "cc": _d("1e-6"), "mL": _d("1e-6"), "ml": _d("1e-6"), "mm^3": _d("1e-9"), "in^3": _IN * _IN * _IN,
        }),
        Dimension("pressure", "Pa", {
            "Pa": _d("1"), "hPa": _d("1e2"), "kPa": _d("1e3"), "MPa": _d("1e6"), "GPa": _d("1e9"),
            "bar": _d("1e5"), "mbar": _d("1e2"), "psi": _PSI, "N/m^2": _d("1"), "N/mm^2": _d("1e6"),
        }),
        Dimension("leakage coefficient", "m^5/(s N)", {
            "m^5/(s N)": _d("1"), "m^3/(s Pa)": _d("1"),
            "L/(min bar)": _d("1e-3") / _d("60") / _d("1e5"), "L/(s bar)": _d("1e-3") / _d("1e5"),
            "cm^3/(s bar)": _d("1e-6") / _d("1e5"),
        }),
        Dimension("flow", "m^3/s", {
            "m^3/s": _d("1"), "L/s": _d("1e-3"), "l/s": _d("1e-3"), "L/min": _d("1e-3") / _d("60"),
            "l/min": _d("1e-3") / _d("60"), "cm^3/s": _d("1e-6"), "mL/s": _d("1e-6"),
        }),
        Dimension("angular velocity", "rad/s", {
            "rad/s": 1.0, "deg/s": _PI_180, "rpm": 2.0 * math.pi / 60.0, "rev/min": 2.0 * math.pi / 60.0,
        }),
        Dimension("rate", "1/s", {"1/s": _d("1"), "s^-1": _d("1")}),
        Dimension("voltage", "V", {"V": _d("1"), "mV": _d("1e-3")}),
    )
}

#: SI unit strings of the parameter fields (``metadata["unit"]``) -> dimension name.
SI_UNIT_DIMENSIONS: dict[str, str] = {d.si_unit: d.name for d in DIMENSIONS.values()}

_SUPERSCRIPTS = str.maketrans({"²": "^2", "³": "^3", "⁴": "^4", "⁵": "^5", "⁻": "^-", "¹": "1", "·": " ", "*": " ", "×": " "})

# "<number> <unit>": a decimal number (TOML/Python style, underscores between digits allowed),
# then optional spaces, then the unit (possibly empty).
_QUANTITY = re.compile(
    r"^\s*(?P<num>[+-]?(?:\d(?:_?\d)*(?:\.(?:\d(?:_?\d)*)?)?|\.\d(?:_?\d)*)(?:[eE][+-]?\d(?:_?\d)*)?)\s*(?P<unit>.*?)\s*$"
)


def normalise_unit(unit: str) -> str:
    """A unit string in the table's form: ``"kg*m²"`` -> ``"kg m^2"``, ``"cm3"`` -> ``"cm^3"``.

    Multiplication signs become single spaces, powers become ``^n``, runs of spaces collapse,
    and spaces next to ``/``, ``(`` and ``)`` go.
    """
    u = unit.replace("**", "^").translate(_SUPERSCRIPTS)
    u = re.sub(r"\^\s*\^", "^", u)  # "m^²" -> "m^^2" -> "m^2"
    u = re.sub(r"(?<=[A-Za-z])(?=-?\d)(?<!\^)", "^", u)  # m3 -> m^3, s-1 -> s^-1
    u = re.sub(r"\s+", " ", u).strip()
    u = re.sub(r"\s*([/()])\s*", r"\1", u)
    # a space before "(" after "/" is gone; restore the space between factors inside parentheses
    return u.replace("^ ", "^")


def _normalised_table(dim: Dimension) -> dict[str, Decimal | float]:
    return {normalise_unit(k): v for k, v in dim.units.items()}


_NORMALISED = {name: _normalised_table(d) for name, d in DIMENSIONS.items()}


def dimension_of(si_unit: str) -> Dimension | None:
    """The dimension of a field whose SI unit string is ``si_unit`` (None if it has none)."""
    name = SI_UNIT_DIMENSIONS.get(si_unit)
    return DIMENSIONS[name] if name else None


def accepted_units(si_unit: str) -> tuple[str, ...]:
    """The unit strings accepted for a field with SI unit ``si_unit`` (the SI unit first)."""
    dim = dimension_of(si_unit)
    if dim is None:
        return (si_unit,)
    return tuple(dim.units)


def _units_text(si_unit: str) -> str:
    return ", ".join(accepted_units(si_unit))


def _dimension_of_unit(unit_norm: str) -> str | None:
    for name, table in _NORMALISED.items():
        if unit_norm in table:
            return name
    return None


def parse_quantity(text: str) -> tuple[Decimal, str] | None:
    """``"210 bar"`` -> ``(Decimal("210"), "bar")``; None if ``text`` does not start with a number."""
    m = _QUANTITY.match(text)
    if not m:
        return None
    return Decimal(m.group("num").replace("_", "")), m.group("unit")


def to_si(value: Any, si_unit: str, *, field: str, source: str | None = None) -> float:
    """Convert a configuration value to a float in ``si_unit``.

    Parameters
    ----------
    value : int, float or str
        A plain number (already in ``si_unit``) or ``"<number> <unit>"``.
    si_unit : str
        The SI unit of the field (its ``metadata["unit"]``).
    field, source : str
        For the error message: the field's name and the file it came from.

    Raises
    ------
    ConfigError
        If the value is not a number or a string with a number and a unit, if the unit is unknown
        or of another dimension, or if the result is not a finite float.
    """
    accepted = _units_text(si_unit)
    dim = dimension_of(si_unit)
    what = f"a {dim.name}" if dim else f"a value in {si_unit}"
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise ConfigError(field, value, f"a number in {si_unit}, or a string '<number> <unit>' with a unit in: {accepted}", source)
    if not isinstance(value, str):
        try:
            out = float(value)
        except OverflowError:
            raise ConfigError(field, value, f"a finite number in {si_unit}", source) from None
        if not math.isfinite(out):
            raise ConfigError(field, value, f"a finite number in {si_unit}", source)
        return out
    parsed = parse_quantity(value)
    if parsed is None:
        raise ConfigError(field, value, f"a number in {si_unit}, or a string '<number> <unit>' with a unit in: {accepted}", source)
    number, unit = parsed
    if not unit:
        raise ConfigError(field, value, f"a unit after the number (one of: {accepted}), or a plain number in {si_unit} without quotes", source)
    unit_norm = normalise_unit(unit)
    table = _NORMALISED[dim.name] if dim else {normalise_unit(si_unit): Decimal(1)}
    factor = table.get(unit_norm)
    if factor is None:
        other = _dimension_of_unit(unit_norm)
        if other is not None:
            reason = f"'{unit}' is a unit of {other}, but {field.rsplit('.', 1)[-1]} is {what}"
        else:
            reason = f"'{unit}' is not a known unit for {what}"
        raise ConfigError(field, value, f"a unit of {dim.name if dim else si_unit} ({reason}); accepted: {accepted}", source)
    with decimal.localcontext() as ctx:
        ctx.prec = 40
        ctx.traps[decimal.Overflow] = False
        ctx.traps[decimal.InvalidOperation] = False
        ctx.Emax = decimal.MAX_EMAX
        ctx.Emin = decimal.MIN_EMIN
        if isinstance(factor, Decimal):
            out = float(number * factor)
        else:
            out = float(number) * factor
    if not math.isfinite(out):
        raise ConfigError(field, value, f"a finite number in {si_unit}", source)
    return out
