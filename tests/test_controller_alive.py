"""The controller's memory of vanished liveliness tokens (trial owners) stays bounded."""

from types import SimpleNamespace

import zenoh

from eha.services.controller.service import GONE_KEYS_KEPT, ControllerService, ControllerSettings


class _Liveliness:
    def __init__(self) -> None:
        self.callback = None

    def declare_subscriber(self, key, callback, history=False):
        self.callback = callback
        return SimpleNamespace(undeclare=lambda: None)


def _watching_controller():
    liveliness = _Liveliness()
    session = SimpleNamespace(liveliness=lambda: liveliness)
    ctl = ControllerService(ControllerSettings(), session=session)
    ctl._watch_alive()
    return ctl, liveliness.callback


def _token(ctl, name, kind):
    return SimpleNamespace(key_expr=ctl.keys.alive(name), kind=kind)


def test_vanished_owners_are_remembered_newest_first_and_bounded():
    ctl, on_token = _watching_controller()
    for k in range(GONE_KEYS_KEPT + 50):
        on_token(_token(ctl, f"tune-{k}", zenoh.SampleKind.PUT))
        on_token(_token(ctl, f"tune-{k}", zenoh.SampleKind.DELETE))
    assert len(ctl._gone_keys) == GONE_KEYS_KEPT
    newest = ctl.keys.alive(f"tune-{GONE_KEYS_KEPT + 49}")
    assert newest in ctl._gone_keys and ctl.keys.alive("tune-0") not in ctl._gone_keys
    on_token(_token(ctl, f"tune-{GONE_KEYS_KEPT + 49}", zenoh.SampleKind.PUT))  # back again: not gone
    assert newest not in ctl._gone_keys and ctl._alive >= {f"tune-{GONE_KEYS_KEPT + 49}"}
