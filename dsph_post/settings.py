"""Every option of a run, with its default, read from a TOML file and the command line.

The settings file has one table per section. Three sections belong to the batch
(``[input]``, ``[output]``, ``[run]``, defined here); every other section belongs to one
pipeline stage and is defined in that stage's own module (its ``Stage.options`` dataclass),
so a new stage brings its options with it. For example::

    [input]
    source = "bi4"          # or "partvtk", "partcsv", or a series prefix like "PartAll"
    case = ""               # case XML or Part_Head.ibi4 (default: found beside the parts)

    [discontinuities]       # dsph_post/stages/discontinuities.py
    q = 0.025               # FDR rate

    [run]
    jobs = 1                # parts processed at once (separate processes)
    scheduler = ""          # "local" or a dask scheduler's address: parts on a cluster

Unknown sections or keys are errors, so a typo never silently falls back to a default.
``dsph-post run --help`` and the README list every section and key.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .checks import choice, in_range, shown
from .errors import SettingsError

#: Sections of the batch itself (every other section belongs to a stage).
BATCH_SECTIONS = ("input", "output", "run")

#: The most parts computed at once (``[run] jobs``, ``--jobs``): each is a process.
MAX_JOBS = 1024


@dataclass
class InputSettings:
    """Which files are read."""

    source: str = ""
    merge_extra: bool = True
    case: str = ""


@dataclass
class OutputSettings:
    """What is written besides the summary and the manifest."""

    vtp: bool = True
    flagged_csv: bool = True
    compressor: str = "lz4"

    def validate(self) -> None:
        """Raise :class:`SettingsError` for an unknown compressor."""
        choice("output.compressor", self.compressor, ("lz4", "zlib", "none"))


@dataclass
class RunSettings:
    """How the batch runs (not part of the results)."""

    jobs: int = 1
    #: ``""``: no cluster; ``"local"``: a dask ``LocalCluster`` of ``jobs`` workers on this
    #: machine; else a dask scheduler's address (``tcp://host:8786``); docs/performance.md.
    scheduler: str = ""

    def validate(self) -> None:
        """Raise :class:`SettingsError` for a job count outside 1..MAX_JOBS or a blank scheduler."""
        if isinstance(self.jobs, bool) or not isinstance(self.jobs, int):
            raise SettingsError(f"run.jobs must be a whole number >= 1, got {self.jobs!r}")
        in_range("run.jobs", self.jobs, 1, MAX_JOBS)
        if not isinstance(self.scheduler, str) or (self.scheduler and not self.scheduler.strip()):
            raise SettingsError(
                f'run.scheduler must be "local" or a dask scheduler address, got {self.scheduler!r}'
            )


def _stage_sections() -> dict[str, Any]:
    """A fresh options object for every registered stage that has options."""
    from .stages import registry  # stages import this module: resolve at call time

    return {name: s.options() for name, s in registry().items() if s.options is not None}


@dataclass
class Settings:
    """All settings of a run: the batch's sections and one section per stage.

    A stage's section is reached as an attribute named after the stage
    (``settings.discontinuities.q``), like the batch's own sections.
    """

    input: InputSettings = field(default_factory=InputSettings)
    output: OutputSettings = field(default_factory=OutputSettings)
    run: RunSettings = field(default_factory=RunSettings)
    stages: dict[str, Any] = field(default_factory=_stage_sections)
    #: The keys a settings file or call set, as ``(section, key)`` (:meth:`update`), for
    #: :meth:`warnings`: an option set to its default value is set all the same.
    given: set[tuple[str, str]] = field(default_factory=set, repr=False, compare=False)

    def __getattr__(self, name: str) -> Any:
        # Only called when normal lookup fails: the stage sections.
        stages = self.__dict__.get("stages")
        if stages is not None and name in stages:
            return stages[name]
        raise AttributeError(f"{type(self).__name__} has no section {name!r}")

    def sections(self) -> dict[str, Any]:
        """Every section by name: the batch's, then the stages' in registry order."""
        return {**{name: getattr(self, name) for name in BATCH_SECTIONS}, **self.stages}

    def validate(self, origin: str | None = None) -> Settings:
        """Check every section; returns self.

        ``origin`` (the settings file, or the API call) starts every message, so a value
        refused here names its key and where it was set.
        """
        try:
            for section in self.sections().values():
                check = getattr(section, "validate", None)
                if check is not None:
                    check()
            self._check_across()
        except SettingsError as exc:
            if origin is None:
                raise
            raise SettingsError(f"{origin}: {exc}") from exc
        return self

    def _check_across(self) -> None:
        """Options of two sections that contradict each other (one section's are its own)."""
        movement, kernel = self.stages.get("movement"), self.stages.get("kernel")
        if movement is None or kernel is None or not movement.tensile:
            return
        if kernel.name not in ("case", "cubic"):
            raise SettingsError(
                f"movement.tensile = true is the cubic spline's correction, but kernel.name = "
                f'"{kernel.name}": set kernel.name = "cubic" (or "case" for a cubic case), '
                "or movement.tensile = false"
            )

    def warnings(self, stages: Iterable[str] | None = None) -> list[str]:
        """What these settings ask for that the run will not use: one message per problem.

        A stage section may say so with ``unused(given)``, ``given`` the names of its keys
        that were set (:attr:`given`) or differ from their defaults (set in code). Only
        the sections of ``stages`` (None: all) are asked. The batch records these once per
        run in the manifest's ``warnings`` (and prints them at the end).
        """
        keep = None if stages is None else set(stages)
        out: list[str] = []
        for name, section in self.stages.items():
            check = getattr(section, "unused", None)
            if check is None or (keep is not None and name not in keep):
                continue
            default = type(section)()
            given = {key for sec, key in self.given if sec == name}
            given |= {
                f.name
                for f in dataclasses.fields(section)
                if getattr(section, f.name) != getattr(default, f.name)
            }
            out.extend(check(given))
        return out

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict ``{section: {key: value}}`` (for the manifest)."""
        return {name: dataclasses.asdict(sec) for name, sec in self.sections().items()}

    def fingerprint(self, stages: Iterable[str] | None = None) -> str:
        """Hash of every setting that shapes the outputs: the manifest's skip key.

        ``stages`` limits the stage sections to those of the stages that run (None: all),
        so an option of a stage that did not run never invalidates a finished part.
        """
        values = self.to_dict()
        values.pop("run")  # how many processes made a part does not change it
        if stages is not None:
            keep = set(stages)
            values = {k: v for k, v in values.items() if k in BATCH_SECTIONS or k in keep}
        text = json.dumps(values, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def update(self, values: dict[str, Any], origin: str = "settings") -> Settings:
        """Apply ``{"section": {"key": value}}`` with type checks; returns self."""
        sections = self.sections()
        for section, table in values.items():
            if section not in sections:
                known = ", ".join(sections)
                raise SettingsError(f"{origin}: unknown section [{section}] (known: {known})")
            if not isinstance(table, dict):
                raise SettingsError(f"{origin}: [{section}] must be a table")
            target = sections[section]
            known = {f.name: f for f in dataclasses.fields(target)}
            for key, value in table.items():
                if key in getattr(target, "REMOVED", {}):
                    why = target.REMOVED[key]
                    raise SettingsError(f"{origin}: {section}.{key} was removed: {why}")
                if key not in known:
                    allowed = ", ".join(known)
                    raise SettingsError(f"{origin}: unknown key {section}.{key} (known: {allowed})")
                # a number option may also take a few words (metadata "words": coherent.cell)
                words = known[key].metadata.get("words", ())
                if not (isinstance(value, str) and value in words):
                    current = known[key].default if words else getattr(target, key)
                    value = _typed(current, value, f"{section}.{key}", origin)
                setattr(target, key, value)
                self.given.add((section, key))
        return self


#: The range of a whole-number setting as read (each key's ``validate`` narrows it).
INT_RANGE = (-(2**63), 2**63 - 1)


def _typed(current: Any, value: Any, name: str, origin: str) -> Any:
    """``value`` checked against the type of the default ``current``.

    Numbers are checked here, where they are read: a float setting must be finite (TOML
    allows ``nan`` and ``inf``) and an integer one within 64 bits, so nothing later meets a
    value no computation can use; each section's ``validate`` then checks its own ranges.
    """
    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise SettingsError(f"{origin}: {name} must be true or false, got {shown(value)}")
    elif isinstance(current, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise SettingsError(f"{origin}: {name} must be a number, got {shown(value)}")
        try:
            value = float(value)
        except OverflowError:
            raise SettingsError(
                f"{origin}: {name} = {shown(value)} is beyond the range of a float"
            ) from None
        if not math.isfinite(value):
            raise SettingsError(f"{origin}: {name} must be a finite number, got {value}")
    elif isinstance(current, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise SettingsError(f"{origin}: {name} must be a whole number, got {shown(value)}")
        if not INT_RANGE[0] <= value <= INT_RANGE[1]:
            raise SettingsError(
                f"{origin}: {name} = {shown(value)} is beyond the range of a 64-bit integer"
            )
    elif isinstance(current, str):
        if not isinstance(value, str):
            raise SettingsError(f"{origin}: {name} must be a string, got {shown(value)}")
        if "\0" in value:
            raise SettingsError(f"{origin}: {name} holds a NUL character")
    return value


def load_settings(path: str | Path | None = None) -> Settings:
    """Defaults, updated by the TOML file at ``path`` when given."""
    settings = Settings()
    if path is not None:
        path = Path(path)
        try:
            values = tomllib.loads(path.read_text(encoding="utf-8-sig"))  # a BOM is fine
        except OSError as exc:
            raise SettingsError(f"{path}: cannot read settings file: {exc.strerror}") from exc
        except UnicodeDecodeError as exc:
            raise SettingsError(
                f"{path}: not UTF-8 text ({exc.reason} at byte {exc.start})"
            ) from exc
        except tomllib.TOMLDecodeError as exc:
            raise SettingsError(f"{path}: not valid TOML: {exc}") from exc
        settings.update(values, origin=str(path))
        return settings.validate(origin=str(path))
    return settings.validate()
