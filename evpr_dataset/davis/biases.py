"""DAVIS346 biases: the three register encodings, the chip's bias list, presets.

Encodings (reference §4.1), each a 16-bit value in the low bits of a BIAS-module
register:

* **coarse-fine** current bias: bit 0 enabled, bit 1 N-type, bit 2 normal (not cascode),
  bit 3 normal (not low) current, bits 4..11 fine (0..255, linear), bits 12..14 coarse
  (0..7, larger = more current, as the host writes it; the FPGA reverses it for the chip);
* **shifted-source** bias (SSP, SSN): bits 0..1 operating mode, 2..3 voltage level,
  4..9 reference value, 10..15 regulator value;
* **VDAC** voltage bias: bits 0..5 voltage in VDD/64 (VDD = 3.3 V), bits 6..8 buffer
  current.

Presets are YAML files shipped in the package (``evpr_dataset.drivers/biases``, kept in
the repository's ``drivers/biases/``) whose keys follow rpg_dvs_ros / libcaer_driver:
``PrBp_coarse``, ``PrBp_fine``, ``PrBp_enabled``; ``AdcRefHigh_volt``,
``AdcRefHigh_curr``; ``SSP_ref``, ``SSP_reg``, ``SSP_mode``, ``SSP_level``.  Names match
case-insensitively and ignoring underscores, so rpg_dvs_ros's ``ONBn`` and
``ADC_RefHigh`` are accepted.
"""

from __future__ import annotations

import enum
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from evpr_dataset.davis.errors import BiasError
from evpr_dataset.errors import yaml_problem

VDD_V = 3.3
COARSE_MAX_CURRENT_A = (11e-12, 94e-12, 756e-12, 6.054e-9, 48.437e-9, 387.5e-9, 3.1e-6, 24.8e-6)
"""Maximum current of each coarse range (libcaer's table, reference §4.1)."""


def _check_range(what: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise BiasError(f"{what} must be an integer in {lo}..{hi}, got {value!r}")
    if not lo <= value <= hi:
        raise BiasError(f"{what} = {value} is out of range; valid values are {lo}..{hi}")
    return value


@dataclass(frozen=True)
class CoarseFineBias:
    """A coarse-fine current bias (``coarse`` 0..7, ``fine`` 0..255)."""

    coarse: int
    fine: int
    n_type: bool = True
    enabled: bool = True
    cascode: bool = False
    low_current: bool = False

    def __post_init__(self) -> None:
        _check_range("coarse", self.coarse, 0, 7)
        _check_range("fine", self.fine, 0, 255)

    def encode(self) -> int:
        """Return the 16-bit register value."""
        return (
            int(self.enabled)
            | int(self.n_type) << 1
            | int(not self.cascode) << 2
            | int(not self.low_current) << 3
            | self.fine << 4
            | self.coarse << 12
        )

    @classmethod
    def decode(cls, value: int) -> CoarseFineBias:
        """Parse a register value (bit 15 and above are ignored, as the FPGA masks them)."""
        return cls(
            coarse=(value >> 12) & 0x7, fine=(value >> 4) & 0xFF, n_type=bool(value & 0b10),
            enabled=bool(value & 0b1), cascode=not value & 0b100,
            low_current=not value & 0b1000,
        )

    @property
    def current_a(self) -> float:
        """Approximate bias current in ampere (coarse maximum x fine / 255; 0 if disabled)."""
        if not self.enabled:
            return 0.0
        return COARSE_MAX_CURRENT_A[self.coarse] * self.fine / 255.0


class ShiftedSourceMode(enum.IntEnum):
    """Operating mode of a shifted-source bias (bits 0..1)."""

    SHIFTED_SOURCE = 0
    HI_Z = 1
    TIED_TO_RAIL = 2


class ShiftedSourceLevel(enum.IntEnum):
    """Voltage level of a shifted-source bias (bits 2..3)."""

    SPLIT_GATE = 0
    SINGLE_DIODE = 1
    DOUBLE_DIODE = 2


@dataclass(frozen=True)
class ShiftedSourceBias:
    """A shifted-source bias (``ref`` and ``reg`` 0..63)."""

    ref: int
    reg: int
    mode: ShiftedSourceMode = ShiftedSourceMode.SHIFTED_SOURCE
    level: ShiftedSourceLevel = ShiftedSourceLevel.SPLIT_GATE

    def __post_init__(self) -> None:
        _check_range("ref", self.ref, 0, 63)
        _check_range("reg", self.reg, 0, 63)

    def encode(self) -> int:
        """Return the 16-bit register value."""
        return int(self.mode) | int(self.level) << 2 | self.ref << 4 | self.reg << 10

    @classmethod
    def decode(cls, value: int) -> ShiftedSourceBias:
        """Parse a register value; unknown mode/level codes raise :class:`BiasError`."""
        try:
            mode = ShiftedSourceMode(value & 0b11)
            level = ShiftedSourceLevel((value >> 2) & 0b11)
        except ValueError as exc:
            raise BiasError(f"0x{value:04X} is not a valid shifted-source bias: {exc}") from exc
        return cls(ref=(value >> 4) & 0x3F, reg=(value >> 10) & 0x3F, mode=mode, level=level)


@dataclass(frozen=True)
class VdacBias:
    """A VDAC voltage bias (``voltage`` 0..63 in VDD/64, ``current`` 0..7)."""

    voltage: int
    current: int

    def __post_init__(self) -> None:
        _check_range("voltage", self.voltage, 0, 63)
        _check_range("current", self.current, 0, 7)

    def encode(self) -> int:
        """Return the 9-bit register value."""
        return self.voltage | self.current << 6

    @classmethod
    def decode(cls, value: int) -> VdacBias:
        """Parse a register value."""
        return cls(voltage=value & 0x3F, current=(value >> 6) & 0x7)

    @property
    def volts(self) -> float:
        """Output voltage in volt."""
        return self.voltage * VDD_V / 64.0


Bias = CoarseFineBias | ShiftedSourceBias | VdacBias


class BiasKind(enum.Enum):
    """Which encoding a bias uses."""

    VDAC = "vdac"
    COARSE_FINE = "coarse_fine"
    SHIFTED_SOURCE = "shifted_source"


_FIELDS: dict[BiasKind, tuple[str, ...]] = {
    BiasKind.VDAC: ("volt", "curr"),
    BiasKind.COARSE_FINE: ("coarse", "fine", "enabled", "cascode", "low_current"),
    BiasKind.SHIFTED_SOURCE: ("ref", "reg", "mode", "level"),
}


@dataclass(frozen=True)
class BiasSpec:
    """One bias of the chip: its name, BIAS-module address, encoding and libcaer default."""

    name: str
    address: int
    kind: BiasKind
    default: Bias
    description: str = ""


def _n(coarse: int, fine: int, *, enabled: bool = True) -> CoarseFineBias:
    return CoarseFineBias(coarse, fine, n_type=True, enabled=enabled)


def _p(coarse: int, fine: int) -> CoarseFineBias:
    return CoarseFineBias(coarse, fine, n_type=False)


_V, _CF, _SS = BiasKind.VDAC, BiasKind.COARSE_FINE, BiasKind.SHIFTED_SOURCE

DAVIS346_BIASES: tuple[BiasSpec, ...] = (
    BiasSpec("ApsOverflowLevel", 0, _V, VdacBias(27, 6), "APS reset-FET gate level"),
    BiasSpec("ApsCas", 1, _V, VdacBias(21, 6), "cascode shielding the DVS photoreceptor"),
    BiasSpec("AdcRefHigh", 2, _V, VdacBias(32, 7), "ADC conversion range, top"),
    BiasSpec("AdcRefLow", 3, _V, VdacBias(1, 7), "ADC conversion range, bottom"),
    BiasSpec("AdcTestVoltage", 4, _V, VdacBias(21, 7), "ADC test input"),
    BiasSpec("LocalBufBn", 8, _CF, _n(5, 164), "internal, leave alone"),
    BiasSpec("PadFollBn", 9, _CF, _n(7, 215, enabled=False), "internal, leave alone"),
    BiasSpec("DiffBn", 10, _CF, _n(4, 39), "differencing amplifier"),
    BiasSpec("OnBn", 11, _CF, _n(5, 255), "ON contrast threshold (OnBn > DiffBn)"),
    BiasSpec("OffBn", 12, _CF, _n(4, 1), "OFF contrast threshold (OffBn < DiffBn)"),
    BiasSpec("PixInvBn", 13, _CF, _n(6, 144), "pixel inverter (AER speed)"),
    BiasSpec("PrBp", 14, _CF, _p(2, 58), "photoreceptor: speed versus noise"),
    BiasSpec("PrSFBp", 15, _CF, _p(1, 16), "photoreceptor source follower"),
    BiasSpec("RefrBp", 16, _CF, _p(4, 25), "refractory period"),
    BiasSpec("ReadoutBufBp", 17, _CF, _p(6, 20), "APS readout buffer"),
    BiasSpec("ApsROSFBn", 18, _CF, _n(6, 219), "APS readout source follower"),
    BiasSpec("AdcCompBp", 19, _CF, _p(5, 20), "ADC comparator"),
    BiasSpec("ColSelLowBn", 20, _CF, _n(0, 1), "column arbiter pull-down"),
    BiasSpec("DACBufBp", 21, _CF, _p(6, 60), "row request pull-up"),
    BiasSpec("LcolTimeoutBn", 22, _CF, _n(5, 49), "timeout after a row event"),
    BiasSpec("AEPdBn", 23, _CF, _n(6, 91), "AER pull-down"),
    BiasSpec("AEPuXBp", 24, _CF, _p(4, 80), "AER pull-up, X"),
    BiasSpec("AEPuYBp", 25, _CF, _p(7, 152), "AER pull-up, Y"),
    BiasSpec("IFRefrBn", 26, _CF, _n(5, 255), "internal, leave alone"),
    BiasSpec("IFThrBn", 27, _CF, _n(5, 255), "internal, leave alone"),
    BiasSpec("BiasBuffer", 34, _CF, _n(5, 254), "bias buffer, leave alone"),
    BiasSpec("SSP", 35, _SS, ShiftedSourceBias(1, 33), "shifted source, P"),
    BiasSpec("SSN", 36, _SS, ShiftedSourceBias(1, 33), "shifted source, N"),
)
"""The DAVIS346 biases in libcaer's write order, with libcaer 3.3's defaults
(``davisCommonSendDefaultChipConfig``; reference §4.2)."""

_BY_NAME = {spec.name: spec for spec in DAVIS346_BIASES}


def _norm(name: str) -> str:
    return name.replace("_", "").replace("-", "").lower()


_BY_NORM = {_norm(spec.name): spec for spec in DAVIS346_BIASES}


def bias_spec(name: str) -> BiasSpec:
    """Return the :class:`BiasSpec` called ``name`` (case and underscores ignored)."""
    spec = _BY_NORM.get(_norm(name))
    if spec is None:
        raise BiasError(
            f"unknown DAVIS346 bias {name!r}; valid biases are "
            + ", ".join(s.name for s in DAVIS346_BIASES)
        )
    return spec


def _as_bool(key: str, value: Any) -> bool:
    if isinstance(value, bool):
        return value
    if isinstance(value, int) and value in (0, 1):
        return bool(value)
    raise BiasError(f"{key} must be true or false, got {value!r}")


def _as_enum(key: str, value: Any, enum_cls: type[enum.IntEnum]) -> Any:
    names = {m.name.lower(): m for m in enum_cls}
    if isinstance(value, str) and value.lower() in names:
        return names[value.lower()]
    if isinstance(value, int) and not isinstance(value, bool):
        try:
            return enum_cls(value)
        except ValueError:
            pass
    raise BiasError(
        f"{key} = {value!r} is not valid; use one of {', '.join(sorted(names))}"
    )


def _apply_field(bias: Bias, fld: str, value: Any, key: str) -> Bias:
    """Return ``bias`` with one preset field changed (``fld`` was checked by the caller)."""
    if isinstance(bias, VdacBias):
        if fld == "volt":
            return replace(bias, voltage=_check_range(key, value, 0, 63))
        return replace(bias, current=_check_range(key, value, 0, 7))
    if isinstance(bias, CoarseFineBias):
        if fld == "coarse":
            return replace(bias, coarse=_check_range(key, value, 0, 7))
        if fld == "fine":
            return replace(bias, fine=_check_range(key, value, 0, 255))
        flag = _as_bool(key, value)
        if fld == "enabled":
            return replace(bias, enabled=flag)
        if fld == "cascode":
            return replace(bias, cascode=flag)
        return replace(bias, low_current=flag)
    if fld == "ref":
        return replace(bias, ref=_check_range(key, value, 0, 63))
    if fld == "reg":
        return replace(bias, reg=_check_range(key, value, 0, 63))
    if fld == "mode":
        return replace(bias, mode=ShiftedSourceMode(_as_enum(key, value, ShiftedSourceMode)))
    return replace(bias, level=ShiftedSourceLevel(_as_enum(key, value, ShiftedSourceLevel)))


class BiasSet(Mapping[str, Bias]):
    """A complete, immutable set of DAVIS346 bias values, keyed by bias name.

    Build one from the libcaer defaults with :meth:`defaults`, from a flat mapping of
    preset keys with :meth:`from_mapping`, or from a preset with :func:`load_preset`.
    """

    def __init__(self, values: Mapping[str, Bias], *, name: str = "custom",
                 source: str = "") -> None:
        missing = [s.name for s in DAVIS346_BIASES if s.name not in values]
        extra = [k for k in values if k not in _BY_NAME]
        if missing or extra:
            raise BiasError(f"a BiasSet needs exactly the DAVIS346 biases; missing {missing}, "
                            f"unknown {extra}")
        for spec in DAVIS346_BIASES:
            expected = type(spec.default)
            if not isinstance(values[spec.name], expected):
                raise BiasError(f"bias {spec.name} must be a {expected.__name__}, got "
                                f"{type(values[spec.name]).__name__}")
        self._values = {s.name: values[s.name] for s in DAVIS346_BIASES}
        self.name = name
        self.source = source

    @classmethod
    def defaults(cls) -> BiasSet:
        """Return the libcaer 3.3 defaults (reference §4.2)."""
        return cls({s.name: s.default for s in DAVIS346_BIASES}, name="libcaer",
                   source="libcaer 3.3 davisCommonSendDefaultChipConfig")

    @classmethod
    def from_mapping(cls, mapping: Mapping[str, Any], *, base: BiasSet | None = None,
                     name: str = "custom", source: str = "") -> BiasSet:
        """Apply preset keys (``PrBp_coarse: 2`` ...) on top of ``base`` (libcaer defaults).

        Unknown bias names, unknown fields and out-of-range values raise
        :class:`BiasError` naming the key and listing what is valid.
        """
        values: dict[str, Bias] = dict(base or cls.defaults())
        for key, value in mapping.items():
            if not isinstance(key, str) or "_" not in key:
                raise BiasError(
                    f"bias key {key!r} must be <bias>_<field>, e.g. PrBp_coarse, "
                    "AdcRefHigh_volt or SSP_ref"
                )
            bias_name, fld = key.rsplit("_", 1)
            if fld == "current" and bias_name.endswith("_low"):
                bias_name, fld = bias_name[: -len("_low")], "low_current"
            spec = bias_spec(bias_name)
            if fld not in _FIELDS[spec.kind]:
                raise BiasError(
                    f"{key}: {spec.name} is a {spec.kind.value} bias whose fields are "
                    + ", ".join(f"{spec.name}_{f}" for f in _FIELDS[spec.kind])
                )
            values[spec.name] = _apply_field(values[spec.name], fld, value, key)
        return cls(values, name=name, source=source)

    def __getitem__(self, name: str) -> Bias:
        return self._values[bias_spec(name).name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._values)

    def __len__(self) -> int:
        return len(self._values)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, BiasSet):
            return NotImplemented
        return self._values == other._values

    def __hash__(self) -> int:
        return hash(tuple(self._values.items()))

    def __repr__(self) -> str:
        return f"BiasSet(name={self.name!r})"

    def registers(self) -> list[tuple[int, int]]:
        """``(address, encoded value)`` of every bias, in libcaer's write order."""
        return [(s.address, self._values[s.name].encode()) for s in DAVIS346_BIASES]

    def to_mapping(self) -> dict[str, int | bool | str]:
        """Return the flat preset keys of every bias (what :meth:`from_mapping` reads)."""
        out: dict[str, int | bool | str] = {}
        for spec in DAVIS346_BIASES:
            b = self._values[spec.name]
            n = spec.name
            if isinstance(b, VdacBias):
                out[f"{n}_volt"] = b.voltage
                out[f"{n}_curr"] = b.current
            elif isinstance(b, CoarseFineBias):
                out[f"{n}_coarse"] = b.coarse
                out[f"{n}_fine"] = b.fine
                out[f"{n}_enabled"] = b.enabled
                if b.cascode:
                    out[f"{n}_cascode"] = True
                if b.low_current:
                    out[f"{n}_low_current"] = True
            else:
                out[f"{n}_ref"] = b.ref
                out[f"{n}_reg"] = b.reg
                out[f"{n}_mode"] = b.mode.name.lower()
                out[f"{n}_level"] = b.level.name.lower()
        return out

    @classmethod
    def from_registers(cls, registers: Mapping[int, int], *, name: str = "device") -> BiasSet:
        """Rebuild a set from register values keyed by BIAS-module address."""
        values: dict[str, Bias] = {}
        for spec in DAVIS346_BIASES:
            if spec.address not in registers:
                raise BiasError(f"no value for bias {spec.name} (address {spec.address})")
            raw = registers[spec.address]
            decoder = type(spec.default)
            values[spec.name] = decoder.decode(raw)
        return cls(values, name=name)


# --- presets -----------------------------------------------------------------------------

PRESET_PACKAGE = "evpr_dataset.drivers"
PRESET_FOLDER = "biases"


def available_presets() -> dict[str, str]:
    """Names of the shipped presets with their one-line descriptions."""
    out: dict[str, str] = {}
    folder = resources.files(PRESET_PACKAGE).joinpath(PRESET_FOLDER)
    for entry in sorted(folder.iterdir(), key=lambda e: e.name):
        if entry.name.endswith(".yaml"):
            doc = yaml.safe_load(entry.read_text(encoding="utf-8")) or {}
            out[entry.name[: -len(".yaml")]] = str(doc.get("description", ""))
    return out


def _yaml_kind(value: Any) -> str:
    """Name what a YAML document holds in YAML's words, not Python's type names."""
    if isinstance(value, list):
        return "list"
    if isinstance(value, str):
        return "string"
    if isinstance(value, bool):
        return "boolean"
    return "number" if isinstance(value, int | float) else "scalar"


def _parse_preset(doc: Any, origin: str) -> BiasSet:
    if not isinstance(doc, Mapping):
        got = "nothing (the file is empty)" if doc is None else f"a {_yaml_kind(doc)}"
        raise BiasError(f"{origin}: a bias preset must be a YAML mapping of bias keys "
                        f"('<bias>_<field>: value' lines), got {got}")
    if "biases" in doc:
        allowed = {"name", "description", "source", "chip", "notes", "biases"}
        extra = sorted(set(doc) - allowed)
        if extra:
            raise BiasError(f"{origin}: unknown top-level key(s) {extra}; valid keys are "
                            f"{sorted(allowed)}")
        biases = doc["biases"]
        if not isinstance(biases, Mapping):
            raise BiasError(f"{origin}: 'biases' must be a mapping of <bias>_<field> keys")
        name = str(doc.get("name", origin))
        source = str(doc.get("source", ""))
    else:
        biases, name, source = doc, origin, ""
    try:
        return BiasSet.from_mapping(biases, name=name, source=source)
    except BiasError as exc:
        raise BiasError(f"{origin}: {exc}") from None


def load_preset(name_or_path: str | Path) -> BiasSet:
    """Load a shipped preset by name (``libcaer``, ``rpg_dvs_ros``, ``ddd17``) or a YAML file.

    A file holds either a full preset (``name``, ``source``, ``biases: {...}``) or just
    the flat bias keys; biases it does not mention keep their libcaer defaults.
    """
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") or path.exists():
        if not path.is_file():
            raise BiasError(f"bias file {path} does not exist; pass a YAML file or one of "
                            f"the presets {', '.join(available_presets())}")
        try:
            doc = yaml.safe_load(path.read_text(encoding="utf-8"))
        except yaml.YAMLError as exc:
            raise BiasError(f"bias file {path} is not valid YAML at {yaml_problem(exc)}") from None
        except UnicodeDecodeError as exc:
            raise BiasError(f"bias file {path} is not UTF-8 text (byte {exc.start}); pass a "
                            "YAML file of biases") from None
        except OSError as exc:
            raise BiasError(f"cannot read bias file {path}: {exc.strerror or exc}") from None
        return _parse_preset(doc, str(path))
    presets = available_presets()
    key = str(name_or_path).replace("-", "_").lower()
    if key not in presets:
        raise BiasError(f"unknown bias preset {str(name_or_path)!r}; shipped presets are "
                        f"{', '.join(presets)} (or pass a .yaml file)")
    entry = resources.files(PRESET_PACKAGE).joinpath(PRESET_FOLDER, f"{key}.yaml")
    return _parse_preset(yaml.safe_load(entry.read_text(encoding="utf-8")), key)
