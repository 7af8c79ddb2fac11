"""Settings of the router."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field

from common.settings import CommaList, ServiceSettings


class RouterSettings(ServiceSettings):
    listen: CommaList = Field(
        default_factory=lambda: ["tcp/127.0.0.1:7447"],
        description="Endpoints the router listens on, comma-separated.",
    )
    auth_dictionary: Path | None = Field(
        None,
        description="user:password file; when given, authentication and access control are on.",
    )
    safety_identities: CommaList = Field(
        default_factory=lambda: ["safety_fis"],
        description="Identities allowed to put on hrc/*/safety/override, comma-separated.",
    )
    tls_certificate: Path | None = Field(None, description="TLS certificate of the router.")
    tls_private_key: Path | None = Field(None, description="TLS private key of the router.")
