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


def test_a_read_of_the_gains_during_a_trial_leaves_the_trial_to_revert_when_its_owner_goes():
    """A gains request naming no values is a read: it must not make a running trial's candidate the
    good set. (A test polled the gains right after killing its tuner; when the poll came before the
    owner's liveliness DELETE, the candidate stayed for good.)"""
    from eha.messages import Request

    ctl, on_token = _watching_controller()
    owner = ctl.keys.alive("tune-1")
    on_token(SimpleNamespace(key_expr=owner, kind=zenoh.SampleKind.PUT))

    def gains(**args):
        return ctl._cmd_gains(Request(args={"set": "healthy", **args}))

    good = gains().state["healthy"]
    trial = gains(kp=good["kp"] * 2, trial=True, lease_s=60.0, owner=owner)
    assert trial.ok and trial.state["trial"] and trial.state["healthy"]["kp"] == good["kp"] * 2
    read = gains()
    assert read.ok and read.state["trial"] and read.state["healthy"]["kp"] == good["kp"] * 2
    on_token(SimpleNamespace(key_expr=owner, kind=zenoh.SampleKind.DELETE))
    assert gains().state["healthy"] == good
