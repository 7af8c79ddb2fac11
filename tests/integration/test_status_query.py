"""Status replies are believed only on the status key of the service they name."""

from __future__ import annotations

from common import keys
from common.codec import encode
from common.runtime import query_status
from tests.message_samples import all_samples

CELL = "status1"


def _status(service: str, instance: str):
    sample = next(s for s in all_samples() if type(s).__name__ == "ServiceStatus")
    return sample.model_copy(update={"cell": CELL, "service": service, "instance": instance})


def _answer(session, key: str, status):
    payload = encode(status)
    return session.declare_queryable(key, lambda query: query.reply(key, payload))


def test_a_status_reply_is_taken_only_on_the_key_of_the_service_it_names(isolated_session):
    session = isolated_session
    queryables = [
        # The bridge's own: taken.
        _answer(session, keys.status(CELL, "robot_bridge", "rb"), _status("robot_bridge", "rb")),
        # The bridge claiming to be the safety FIS on its own key: access control lets it
        # reply there, so only the key check can tell.
        _answer(session, keys.status(CELL, "robot_bridge", "x"), _status("safety_fis", "x")),
        # A key in the bridge's output subtree shaped like a status key.
        _answer(session, f"hrc/{CELL}/robot/FORGED/status", _status("safety_fis", "FORGED")),
    ]
    try:
        statuses = query_status(session, CELL, timeout_s=1.0)
    finally:
        for queryable in queryables:
            queryable.undeclare()
    assert [(s.service, s.instance) for s in statuses] == [("robot_bridge", "rb")]
