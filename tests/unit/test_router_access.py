import pytest

from services.router.access import (
    CredentialsError,
    access_control,
    read_identities,
    router_config,
)


def _writers(acl: dict, key: str) -> set[str]:
    """Identities allowed an ingress put on exactly this key expression."""
    rules = {
        r["id"]
        for r in acl["rules"]
        if "put" in r["messages"] and "ingress" in r["flows"] and key in r["key_exprs"]
    }
    subjects = {s["id"]: s["usernames"] for s in acl["subjects"]}
    names = set()
    for policy in acl["policies"]:
        if rules & set(policy["rules"]):
            for subject in policy["subjects"]:
                names.update(subjects[subject])
    return names


IDENTITIES = ["launcher", "robot_bridge", "safety_fis", "workcell_sim", "sensor_fusion"]


def test_each_stream_has_only_its_writer():
    acl = access_control(IDENTITIES, ["safety_fis"])
    assert acl["default_permission"] == "deny"
    assert _writers(acl, "hrc/*/safety/override") == {"safety_fis"}
    assert _writers(acl, "hrc/*/robot/**") == {"robot_bridge"}
    assert _writers(acl, "hrc/*/sensors/**") == {"workcell_sim"}
    assert _writers(acl, "hrc/*/sim/**") == {"workcell_sim"}
    assert _writers(acl, "hrc/*/perception/**") == {"sensor_fusion"}
    assert _writers(acl, "hrc/**") == set(), "nobody may put on the whole bus"


def test_read_only_identities_write_nothing():
    acl = access_control(IDENTITIES, ["safety_fis"])
    assert not [p for p in acl["policies"] if p["id"] == "launcher_writes"]
    assert _writers(acl, "hrc/*/robot/**") == {"robot_bridge"}


def test_no_safety_identity_is_an_error():
    with pytest.raises(CredentialsError, match="nobody could move the robot"):
        access_control(["robot_bridge"], ["safety_fis"])


def test_dictionary_parsing(tmp_path):
    path = tmp_path / "creds.txt"
    path.write_text("safety_fis:pw1\nrobot_bridge:pw:with:colons\n")
    assert read_identities(path) == ["safety_fis", "robot_bridge"]
    path.write_text("broken-line\n")
    with pytest.raises(CredentialsError, match="user:password"):
        read_identities(path)
    # zenoh refuses the file for a blank or comment line, and reads "#user:pw" as a user
    # "#user" who can log in: each is refused here with its line.
    for text in ("# team\nsafety_fis:pw\n", "safety_fis:pw\n\nobserver:pw\n",
                 "#observer:old\nsafety_fis:pw\n"):  # fmt: skip
        path.write_text(text)
        with pytest.raises(CredentialsError, match=r"creds\.txt:[12]: a blank or comment line"):
            read_identities(path)
    path.write_text("safety_fis:first\nsafety_fis:second\n")
    with pytest.raises(CredentialsError, match="listed twice"):
        read_identities(path)
    with pytest.raises(CredentialsError):
        read_identities(tmp_path / "missing.txt")


def test_open_router_has_no_auth_and_no_acl():
    config = router_config(
        listen=["tcp/127.0.0.1:7447"], connect=[], dictionary_file=None,
        safety_identities=["safety_fis"], user=None, password=None, tls_certificate=None,
        tls_private_key=None, tls_root_ca=None,
    )  # fmt: skip
    assert config["mode"] == "router"
    assert "access_control" not in config and "transport" not in config


def test_tls_needs_certificate_and_key(tmp_path):
    with pytest.raises(CredentialsError, match="TLS"):
        router_config(
            listen=["tls/127.0.0.1:7447"], connect=[], dictionary_file=None,
            safety_identities=[], user=None, password=None,
            tls_certificate=tmp_path / "c.pem", tls_private_key=None, tls_root_ca=None,
        )  # fmt: skip
