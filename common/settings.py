"""Service settings: one pydantic-settings model per service, from flags, HRC_* and a file.

Precedence, highest first: command-line flag, `HRC_*` environment variable, config file
(`--config FILE`, YAML or JSON, keys as the field names), the field's default. The argument
parser is built from the model, so `--help` documents every field with its variable and
default and no option exists that the model does not know. A bad option, value or file ends
the process with a clear message and exit code 2.
"""

from __future__ import annotations

import argparse
import contextvars
import json
import math
import os
import re
import socket
import sys
import types
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar

import yaml
from pydantic import BeforeValidator, Field, ValidationError, field_validator
from pydantic.fields import FieldInfo
from pydantic_settings import (
    BaseSettings,
    NoDecode,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
)

ENV_PREFIX = "HRC_"
S = TypeVar("S", bound="ServiceSettings")
_config_file: contextvars.ContextVar[Path | None] = contextvars.ContextVar(
    "config_file", default=None
)


class SettingsError(Exception):
    """Settings that cannot be loaded: an unreadable or malformed config file."""


def default_instance() -> str:
    """A key-safe instance name unique per host and process, so replicas never collide."""
    host = re.sub(r"[^A-Za-z0-9_\-]", "-", socket.gethostname())[:40] or "host"
    return f"{host}-{os.getpid()}"


def _split_commas(value: Any) -> Any:
    if isinstance(value, str):
        return [part.strip() for part in value.split(",") if part.strip()]
    return value


# A list given as "a,b,c" on the command line or in an HRC_* variable (not as JSON).
CommaList = Annotated[list[str], NoDecode, BeforeValidator(_split_commas)]
EndpointList = CommaList
# A point "x,y,z" (metres), the same way.
CommaVector3 = Annotated[tuple[float, float, float], NoDecode, BeforeValidator(_split_commas)]


class ServiceSettings(BaseSettings):
    """What every service and the router share: the cell, the bus and the logs."""

    # No setting takes inf or NaN: each would silently switch off the check it sets (a
    # voxel of inf merges the whole cell into one voxel, a timeout of inf never fires).
    model_config = SettingsConfigDict(
        env_prefix=ENV_PREFIX, extra="forbid", frozen=True, validate_default=True,
        allow_inf_nan=False,
    )  # fmt: skip

    cell: str = Field(
        "cell1",
        description="Cell name: the {cell} chunk of every key.",
        pattern=r"^[A-Za-z0-9_\-]+$",
    )
    instance: str = Field(
        default_factory=default_instance,
        description="Instance name of this process (default: host and pid).",
        pattern=r"^[A-Za-z0-9_\-]+$",
    )
    mode: Literal["client", "peer"] = Field(
        "client", description="Zenoh mode: client of a router, or peer."
    )
    connect: EndpointList = Field(
        default_factory=list, description="Zenoh endpoints to connect to, comma-separated."
    )
    listen: EndpointList = Field(
        default_factory=list, description="Zenoh endpoints to listen on, comma-separated."
    )
    user: str | None = Field(None, description="User name for the router's authentication.")
    password: str | None = Field(
        None, description="Password for the router's authentication (prefer password_file)."
    )
    password_file: Path | None = Field(
        None, description="File holding the password (first line), e.g. a Docker secret."
    )
    tls_root_ca: Path | None = Field(
        None, description="CA certificate to verify the router's TLS certificate."
    )
    config: Path | None = Field(None, description="Optional YAML or JSON config file.")
    log_level: Literal["DEBUG", "INFO", "WARNING", "ERROR"] = Field(
        "INFO", description="Log level."
    )
    compute_threads: int = Field(
        1,
        ge=1,
        description="Threads of the native pools numpy computes in (BLAS, OpenMP). With 1 the "
        "cell's processes share a small machine's cores without idle pool threads spinning "
        "against the frame loops.",
    )

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        return init_settings, env_settings, _ConfigFileSource(settings_cls, _config_file.get())

    @field_validator("password_file", "tls_root_ca")
    @classmethod
    def _readable(cls, value: Path | None) -> Path | None:
        if value is not None and not value.is_file():
            raise ValueError(f"{value} is not a readable file")
        return value

    def resolved_password(self) -> str | None:
        if self.password_file is not None:
            return self.password_file.read_text().splitlines()[0].strip()
        return self.password


class _ConfigFileSource(PydanticBaseSettingsSource):
    def __init__(self, settings_cls: type[BaseSettings], path: Path | None) -> None:
        super().__init__(settings_cls)
        self._values = _read_config_file(path) if path is not None else {}

    def get_field_value(self, field: FieldInfo, field_name: str) -> tuple[Any, str, bool]:
        return self._values.get(field_name), field_name, False

    def __call__(self) -> dict[str, Any]:
        return dict(self._values)


def _read_config_file(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SettingsError(f"cannot read config file {path}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise SettingsError(f"config file {path} is not UTF-8 text: {exc.reason}") from None
    try:
        values = json.loads(text) if path.suffix == ".json" else yaml.safe_load(text)
    except RecursionError:
        raise SettingsError(f"config file {path} nests too deeply") from None
    except (ValueError, yaml.YAMLError) as exc:
        raise SettingsError(f"config file {path} is not valid YAML/JSON: {exc}") from None
    if values is None:
        return {}
    if not isinstance(values, dict):
        raise SettingsError(f"config file {path} must hold a mapping of setting names")
    return {str(k).replace("-", "_"): v for k, v in values.items()}


def build_parser(
    settings_cls: type[ServiceSettings], prog: str, description: str
) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=prog,
        description=description,
        epilog=f"Every option can also be set with its {ENV_PREFIX}* environment variable or "
        "in the --config file; flags win over variables, variables over the file.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    for name, field in settings_cls.model_fields.items():
        _add_option(parser, name, field)
    return parser


def seconds_argument(text: str) -> float:
    """An argparse type: a finite duration above 0, or a usage error naming the text."""
    try:
        seconds = float(text)
    except ValueError:
        seconds = math.nan
    if not (math.isfinite(seconds) and seconds > 0):
        raise argparse.ArgumentTypeError(f"seconds above 0 s, not {text!r}")
    return seconds


def _shown(default: Any) -> str:
    """A default as it would be typed: a path as its text (relative ones are relative to
    the working directory), anything else as its repr."""
    return f"{str(default)!r}" if isinstance(default, Path) else repr(default)


def _add_option(parser: argparse.ArgumentParser, name: str, field: FieldInfo) -> None:
    flag = "--" + name.replace("_", "-")
    env = ENV_PREFIX + name.upper()
    default = "(computed)" if field.default_factory is not None else _shown(field.default)
    if name == "password":
        default = "None"
    help_text = f"{field.description or ''} [{env}; default {default}]"
    kwargs: dict[str, Any] = {"dest": name, "default": argparse.SUPPRESS, "help": help_text}
    annotation = _strip_optional(field.annotation)
    if annotation is bool:
        kwargs["action"] = argparse.BooleanOptionalAction
    else:
        choices = _literal_choices(annotation)
        if choices:
            kwargs["choices"] = choices
        kwargs["metavar"] = _metavar(annotation, choices)
    parser.add_argument(flag, **kwargs)


def _strip_optional(annotation: Any) -> Any:
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return annotation


def _literal_choices(annotation: Any) -> list[str] | None:
    if typing.get_origin(annotation) is Literal:
        return [str(a) for a in typing.get_args(annotation)]
    return None


def _metavar(annotation: Any, choices: list[str] | None) -> str | None:
    if choices:
        return None
    if typing.get_origin(annotation) is list:
        return "A,B,..."
    return getattr(annotation, "__name__", "VALUE").upper()


def load_settings(
    settings_cls: type[S], argv: Sequence[str] | None, prog: str, description: str
) -> S:
    """Parse flags, environment and config file into `settings_cls`; exit 2 on any error."""
    parser = build_parser(settings_cls, prog, description)
    given = vars(parser.parse_args(argv))
    config = given.get("config") or os.environ.get(ENV_PREFIX + "CONFIG")
    token = _config_file.set(Path(config) if config else None)
    try:
        return settings_cls(**given)
    except ValidationError as exc:
        parser.exit(2, f"{prog}: error: invalid settings:\n{_describe(exc)}\n")
    except SettingsError as exc:
        parser.exit(2, f"{prog}: error: {exc}\n")
    finally:
        _config_file.reset(token)
    raise AssertionError("unreachable")


def _describe(exc: ValidationError) -> str:
    lines = []
    for error in exc.errors():
        where = ".".join(str(p) for p in error["loc"])
        if not where:  # a rule across several settings
            lines.append(f"  {error['msg']}")
            continue
        env = ENV_PREFIX + where.upper()
        lines.append(f"  --{where.replace('_', '-')} ({env}): {error['msg']}")
    return "\n".join(lines)


def config_digest(settings: BaseSettings) -> str:
    """A short digest of the effective configuration, secrets left out, for status replies."""
    import hashlib

    values = settings.model_dump(mode="json", exclude={"password", "instance"})
    return hashlib.sha256(json.dumps(values, sort_keys=True).encode()).hexdigest()[:12]


def exit_with_error(prog: str, message: str) -> typing.NoReturn:
    sys.stderr.write(f"{prog}: error: {message}\n")
    raise SystemExit(2)
