"""A small GPIO interface: solenoid outputs, encoder edge callbacks, the motor PWM.

Backends
--------
:class:`FakeGPIO`
    Records every level and duty and lets tests fire edges.
:class:`LgpioGPIO`
    The Raspberry Pi (4 and 5) through ``lgpio``, the kernel GPIO character
    device library that Raspberry Pi OS ships and gpiozero 2 prefers
    underneath. It is used directly because gpiozero's PWM device rounds the
    duty to whole percent (``int(value * 100)``), 0.13 V steps at the motor,
    and its callbacks do not give the edge's level. Edge callbacks come from
    lgpio's alert thread with kernel timestamps. The motor PWM is either the
    SoC's hardware PWM through sysfs (:class:`SysfsPWM`, default: jitter-free,
    keeps running at the last duty if the process dies) or lgpio's
    software-timed ``tx_pwm`` (any pin, but timing jitter becomes ripple).

Pins are BCM GPIO numbers.
"""

from __future__ import annotations

import os
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from pathlib import Path
from typing import Literal

from eha.hardware.errors import HardwareError

EdgeCallback = Callable[[int, int], None]
"""``callback(pin, level)``, called on both edges."""

Pull = Literal["none", "up", "down"]


class GPIOError(HardwareError):
    """A GPIO or PWM operation failed."""


class GPIO(ABC):
    """What the I/O bridge needs from a GPIO backend."""

    @abstractmethod
    def claim_output(self, pin: int, level: int = 0) -> None:
        """Make ``pin`` an output at ``level``."""

    @abstractmethod
    def write(self, pin: int, level: int) -> None:
        """Drive an output."""

    @abstractmethod
    def read(self, pin: int) -> int:
        """Level of a pin (0/1)."""

    @abstractmethod
    def watch(self, pin: int, callback: EdgeCallback, pull: Pull = "none") -> None:
        """Make ``pin`` an input and call ``callback(pin, level)`` on every edge."""

    @abstractmethod
    def start_pwm(self, pin: int, frequency: float, duty: float) -> None:
        """Start PWM on ``pin`` at ``frequency`` Hz and ``duty`` (0..1)."""

    @abstractmethod
    def set_duty(self, pin: int, duty: float) -> None:
        """Change the duty (0..1) of a running PWM."""

    @abstractmethod
    def close(self) -> None:
        """Release the pins; a hardware PWM keeps its last duty (see :mod:`eha.hardware.motor`)."""


class FakeGPIO(GPIO):
    """In-memory GPIO.

    Attributes
    ----------
    levels : dict
        Pin -> level, outputs and inputs.
    pwm : dict
        Pin -> ``(frequency, duty)``.
    history : list
        ``(pin, level_or_duty)`` for every output write and duty change, in order.
    fault : OSError or None
        When set, writes and duty changes raise :class:`GPIOError` from it.
    """

    def __init__(self) -> None:
        self.levels: dict[int, int] = {}
        self.outputs: set[int] = set()
        self.pwm: dict[int, tuple[float, float]] = {}
        self.history: list[tuple[int, float]] = []
        self._callbacks: dict[int, list[EdgeCallback]] = {}
        self.fault: OSError | None = None
        self.closed = False

    def _check(self) -> None:
        if self.fault is not None:
            raise GPIOError(str(self.fault)) from self.fault

    def claim_output(self, pin: int, level: int = 0) -> None:
        self.outputs.add(pin)
        self.levels[pin] = int(bool(level))
        self.history.append((pin, self.levels[pin]))

    def write(self, pin: int, level: int) -> None:
        self._check()
        if pin not in self.outputs:
            raise GPIOError(f"GPIO {pin} is not an output")
        self.levels[pin] = int(bool(level))
        self.history.append((pin, self.levels[pin]))

    def read(self, pin: int) -> int:
        return self.levels.get(pin, 0)

    def watch(self, pin: int, callback: EdgeCallback, pull: Pull = "none") -> None:
        self.levels.setdefault(pin, 1 if pull == "up" else 0)
        self._callbacks.setdefault(pin, []).append(callback)

    def start_pwm(self, pin: int, frequency: float, duty: float) -> None:
        self.pwm[pin] = (float(frequency), float(duty))
        self.history.append((pin, float(duty)))

    def set_duty(self, pin: int, duty: float) -> None:
        self._check()
        if pin not in self.pwm:
            raise GPIOError(f"no PWM running on GPIO {pin}")
        self.pwm[pin] = (self.pwm[pin][0], float(duty))
        self.history.append((pin, float(duty)))

    def close(self) -> None:
        self.closed = True

    # -- test side --
    def fire_edge(self, pin: int, level: int) -> None:
        """An input changes to ``level``: callbacks run as on the backend's alert thread."""
        self.levels[pin] = int(bool(level))
        for callback in self._callbacks.get(pin, []):
            callback(pin, self.levels[pin])

    def duty(self, pin: int) -> float:
        return self.pwm[pin][1]


class SysfsPWM:
    """One channel of the kernel PWM class (``/sys/class/pwm/pwmchip<N>/pwm<M>``).

    On a Raspberry Pi 4 enable it with ``dtoverlay=pwm,pin=18,func=2`` in
    ``config.txt`` (GPIO 18 = chip 0 channel 0); a Pi 5's RP1 PWM has its
    own chip and channel numbers (see ``/sys/class/pwm``).
    Period and duty are integers in nanoseconds: 100 000 steps at 10 kHz.
    """

    def __init__(self, chip: int = 0, channel: int = 0, root: str | os.PathLike = "/sys/class/pwm",
                 export_timeout_s: float = 1.0) -> None:
        self.chip_dir = Path(root) / f"pwmchip{chip}"
        self.channel = channel
        self.dir = self.chip_dir / f"pwm{channel}"
        self.period_ns = 0
        self._export_timeout_s = export_timeout_s

    def _write(self, name: str, value: int) -> None:
        try:
            (self.dir / name).write_text(f"{value}\n")
        except OSError as exc:
            raise GPIOError(f"{self.dir / name}: {exc}") from exc

    def start(self, frequency: float, duty: float) -> None:
        if not self.dir.exists():
            try:
                (self.chip_dir / "export").write_text(f"{self.channel}\n")
            except OSError as exc:
                raise GPIOError(f"cannot export PWM channel {self.channel} of {self.chip_dir}: {exc} "
                                "(is the pwm overlay enabled in config.txt?)") from exc
            deadline = time.monotonic() + self._export_timeout_s
            while not (self.dir / "period").exists():  # udev fixes permissions asynchronously
                if time.monotonic() > deadline:
                    raise GPIOError(f"{self.dir} did not appear after export")
                time.sleep(0.01)
        period = int(round(1e9 / frequency))
        self._write("duty_cycle", 0)  # duty must never exceed the period, old or new
        self._write("period", period)
        self.period_ns = period
        self.set_duty(duty)
        self._write("enable", 1)

    def set_duty(self, duty: float) -> None:
        self._write("duty_cycle", int(round(min(max(duty, 0.0), 1.0) * self.period_ns)))


class LgpioGPIO(GPIO):
    """Raspberry Pi GPIO through ``lgpio`` (imported here only).

    Parameters
    ----------
    chip : int
        ``/dev/gpiochip<N>`` (0 on a Pi 4 and on a Pi 5 with a current kernel).
    pwm : {"hardware", "software"}
        Motor PWM through :class:`SysfsPWM` or lgpio's ``tx_pwm``.
    pwm_chip, pwm_channel : int
        The sysfs PWM channel routed to the PWM pin (hardware PWM only).
    """

    def __init__(self, chip: int = 0, pwm: Literal["hardware", "software"] = "hardware",
                 pwm_chip: int = 0, pwm_channel: int = 0) -> None:
        import lgpio

        self._lg = lgpio
        try:
            self._h = lgpio.gpiochip_open(chip)
        except lgpio.error as exc:
            raise GPIOError(f"cannot open /dev/gpiochip{chip}: {exc}") from exc
        self._pwm_kind = pwm
        self._hw_pwm = SysfsPWM(pwm_chip, pwm_channel) if pwm == "hardware" else None
        self._soft_pwm: dict[int, float] = {}
        self._callbacks: list = []
        self._claimed: set[int] = set()

    def _call(self, fn, *args):
        try:
            return fn(self._h, *args)
        except self._lg.error as exc:
            raise GPIOError(f"{fn.__name__}{args}: {exc}") from exc

    def claim_output(self, pin: int, level: int = 0) -> None:
        self._call(self._lg.gpio_claim_output, pin, int(bool(level)))
        self._claimed.add(pin)

    def write(self, pin: int, level: int) -> None:
        self._call(self._lg.gpio_write, pin, int(bool(level)))

    def read(self, pin: int) -> int:
        return int(self._call(self._lg.gpio_read, pin))

    def watch(self, pin: int, callback: EdgeCallback, pull: Pull = "none") -> None:
        lg = self._lg
        flags = {"none": lg.SET_PULL_NONE, "up": lg.SET_PULL_UP, "down": lg.SET_PULL_DOWN}[pull]
        self._call(lg.gpio_claim_alert, pin, lg.BOTH_EDGES, flags)
        self._claimed.add(pin)

        def on_alert(_chip: int, gpio: int, level: int, _tick: int) -> None:
            if level in (0, 1):  # 2 is lgpio's watchdog timeout report, not an edge
                callback(gpio, level)

        self._callbacks.append(lg.callback(self._h, pin, lg.BOTH_EDGES, on_alert))

    def start_pwm(self, pin: int, frequency: float, duty: float) -> None:
        if self._hw_pwm is not None:
            self._hw_pwm.start(frequency, duty)
        else:
            self.claim_output(pin, 0)
            self._soft_pwm[pin] = frequency
            self.set_duty(pin, duty)

    def set_duty(self, pin: int, duty: float) -> None:
        if self._hw_pwm is not None:
            self._hw_pwm.set_duty(duty)
        else:
            self._call(self._lg.tx_pwm, pin, self._soft_pwm[pin], 100.0 * min(max(duty, 0.0), 1.0))

    def close(self) -> None:
        for cb in self._callbacks:
            cb.cancel()
        self._callbacks.clear()
        try:
            self._lg.gpiochip_close(self._h)  # frees every claimed line; a software PWM stops here
        except self._lg.error:
            pass  # closing is best effort: the process is ending anyway
