import pytest

from services.router.access import (
    CredentialsError,
    access_control,
    read_identities,
    router_config,
)


def _ingress_put_rules(acl: dict, key: str) -> set[str]:
    return {
        rule["id"]
        for rule in acl["rules"]
        if "put" in rule["messages"] and "ingress" in rule["flows"] and key in rule["key_exprs"]
    }


def test_only_safety_subjects_may_put_the_override():
    acl = access_control(["robot_bridge", "safety_fis", "workcell_sim"], ["safety_fis"])
    assert acl["default_permission"] == "deny"
    writers = _ingress_put_rules(acl, "hrc/*/safety/override")
    for policy in acl["policies"]:
        if writers & set(policy["rules"]):
            subjects = [s for s in acl["subjects"] if s["id"] in policy["subjects"]]
            assert all(s["usernames"] == ["safety_fis"] for s in subjects)
    # No bus rule reaches the override key by a wildcard.
    bus = next(r for r in acl["rules"] if r["id"] == "bus")
    assert not any("safety" in k or k.startswith("hrc/**") for k in bus["key_exprs"])


def test_no_safety_identity_is_an_error():
    with pytest.raises(CredentialsError, match="nobody could move the robot"):
        access_control(["robot_bridge"], ["safety_fis"])


def test_dictionary_parsing(tmp_path):
    path = tmp_path / "creds.txt"
    path.write_text("# comment\nsafety_fis:pw1\n\nrobot_bridge:pw:with:colons\n")
    assert read_identities(path) == ["safety_fis", "robot_bridge"]
    path.write_text("broken-line\n")
    with pytest.raises(CredentialsError, match="user:password"):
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
