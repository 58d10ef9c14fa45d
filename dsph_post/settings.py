"""Every option of a run, with its default, read from a TOML file and the command line.

The settings file has one table per section, e.g.::

    [input]
    source = "bi4"          # or "partvtk", "partcsv", or a series prefix like "PartAll"
    case = ""               # case XML or Part_Head.ibi4 (default: found beside the parts)

    [discontinuities]
    q = 0.025               # FDR rate
    sigma = "particle"      # or "pooled" (one noise level over the frame's fluid)
    fdr_quantile = "normal" # or "t" (Student-t, m - 1 degrees of freedom)
    coefficients = "inside" # or "all" (the paper's literal reading; see METHOD.md 3.3)
    backend = "fast"        # or "reference" (the per-particle loop the tests compare with)

    [run]
    jobs = 1                # parts processed at once (separate processes)

Unknown sections or keys are errors, so a typo never silently falls back to a default.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import SettingsError


@dataclass
class InputSettings:
    """Which files are read."""

    source: str = ""
    merge_extra: bool = True
    case: str = ""


@dataclass
class DiscontinuitySettings:
    """The coiflet-DWT + FDR detector (METHOD.md section 3)."""

    q: float = 0.025
    sigma: str = "particle"
    fdr_quantile: str = "normal"
    coefficients: str = "inside"
    backend: str = "fast"

    def validate(self) -> None:
        """Raise :class:`SettingsError` for an option outside its allowed values."""
        if not 0 < self.q < 1:
            raise SettingsError(f"discontinuities.q must be in (0, 1), got {self.q}")
        _choice("discontinuities.sigma", self.sigma, ("particle", "pooled"))
        _choice("discontinuities.fdr_quantile", self.fdr_quantile, ("normal", "t"))
        _choice("discontinuities.coefficients", self.coefficients, ("inside", "all"))
        _choice("discontinuities.backend", self.backend, ("fast", "reference"))


@dataclass
class OutputSettings:
    """What is written besides the summary and the manifest."""

    vtp: bool = True
    flagged_csv: bool = True
    compressor: str = "lz4"

    def validate(self) -> None:
        """Raise :class:`SettingsError` for an unknown compressor."""
        _choice("output.compressor", self.compressor, ("lz4", "zlib", "none"))


@dataclass
class RunSettings:
    """How the batch runs (not part of the results)."""

    jobs: int = 1

    def validate(self) -> None:
        """Raise :class:`SettingsError` for a job count below 1."""
        if isinstance(self.jobs, bool) or not isinstance(self.jobs, int) or self.jobs < 1:
            raise SettingsError(f"run.jobs must be a whole number >= 1, got {self.jobs!r}")


@dataclass
class Settings:
    """All settings of a run."""

    input: InputSettings = field(default_factory=InputSettings)
    discontinuities: DiscontinuitySettings = field(default_factory=DiscontinuitySettings)
    output: OutputSettings = field(default_factory=OutputSettings)
    run: RunSettings = field(default_factory=RunSettings)

    def validate(self) -> Settings:
        """Check every section; returns self."""
        self.discontinuities.validate()
        self.output.validate()
        self.run.validate()
        return self

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (for the manifest)."""
        return dataclasses.asdict(self)

    def fingerprint(self) -> str:
        """Hash of every setting that shapes the outputs: the manifest's skip key."""
        values = self.to_dict()
        values.pop("run")  # how many processes made a part does not change it
        text = json.dumps(values, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def update(self, values: dict[str, Any], origin: str = "settings") -> Settings:
        """Apply ``{"section": {"key": value}}`` with type checks; returns self."""
        for section, table in values.items():
            if not any(f.name == section for f in dataclasses.fields(self)):
                raise SettingsError(f"{origin}: unknown section [{section}]")
            if not isinstance(table, dict):
                raise SettingsError(f"{origin}: [{section}] must be a table")
            target = getattr(self, section)
            known = {f.name: f for f in dataclasses.fields(target)}
            for key, value in table.items():
                if key not in known:
                    allowed = ", ".join(known)
                    raise SettingsError(f"{origin}: unknown key {section}.{key} (known: {allowed})")
                current = getattr(target, key)
                if isinstance(current, bool):
                    if not isinstance(value, bool):
                        raise SettingsError(f"{origin}: {section}.{key} must be true or false")
                elif isinstance(current, float):
                    if isinstance(value, bool) or not isinstance(value, int | float):
                        raise SettingsError(f"{origin}: {section}.{key} must be a number")
                    value = float(value)
                elif isinstance(current, int):
                    if isinstance(value, bool) or not isinstance(value, int):
                        raise SettingsError(f"{origin}: {section}.{key} must be a whole number")
                elif isinstance(current, str) and not isinstance(value, str):
                    raise SettingsError(f"{origin}: {section}.{key} must be a string")
                setattr(target, key, value)
        return self


def _choice(name: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise SettingsError(f"{name} must be one of {', '.join(allowed)}; got '{value}'")


def load_settings(path: str | Path | None = None) -> Settings:
    """Defaults, overridden by the TOML file at ``path`` when given."""
    settings = Settings()
    if path is not None:
        path = Path(path)
        try:
            values = tomllib.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise SettingsError(f"{path}: cannot read settings file: {exc.strerror}") from exc
        except UnicodeDecodeError as exc:
            raise SettingsError(
                f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})"
            ) from exc
        except tomllib.TOMLDecodeError as exc:
            raise SettingsError(f"{path}: not valid TOML: {exc}") from exc
        settings.update(values, origin=str(path))
        try:
            return settings.validate()
        except SettingsError as exc:
            raise SettingsError(f"{path}: {exc}") from exc
    return settings.validate()
