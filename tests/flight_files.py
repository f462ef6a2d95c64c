"""Shared data and helpers of the process tests: the simulator's home, short paper-5-like
scenarios and a poll-until helper."""

import time

HOME = (-35.363261, 149.165230, 584.0)
"""lat deg, lon deg, alt m AMSL (ArduPilot SITL's default home)."""

_TRACK = {
    True: '[[phases]]\nend = 4.0\nmode = "avoid"\n[[phases]]\nmode = "track"\n'
          'dcore = { kind = "sine", amplitude_deg = -60.0, period = 8.0, t0 = 4.0 }\n',
    False: '[[phases]]\nmode = "track"\ndcore = { kind = "constant", deg = 0.0 }\n',
}


def short_scenario(t_max: float, obstacle_north: float = 400.0, sine: bool = True) -> str:
    """A TOML scenario of paper-5's five UAVs, ``t_max`` s long, one obstacle
    ``obstacle_north`` m north; 4 s of avoidance then a sine turn, or (``sine=False``)
    straight tracking north."""
    return (f'name = "short"\nt_max = {t_max}\nts = 0.5\n'
            f'obstacles = [[{obstacle_north}, 40.0, 5.0]]\n[start]\nkind = "fixed"\n'
            'positions = [[22.0, 108.0], [25.6, 114.5], [24.7, 117.0], [10.5, 113.9], '
            '[8.5, 120.7]]\nvelocities = [[10.0, 0.0]]\n' + _TRACK[sine])


def wait_until(pred, timeout: float = 60.0, step: float = 0.05):
    """Poll ``pred()`` every ``step`` wall s until it returns something truthy or
    ``timeout`` wall s have passed; returns its last value (so ``assert wait_until(...)``).

    For the process tests: wait for what a subprocess has done instead of sleeping a fixed
    time that a loaded machine may not honour. ``timeout`` is a generous deadline, not the
    expected wait."""
    deadline = time.monotonic() + timeout
    while True:
        got = pred()
        if got or time.monotonic() >= deadline:
            return got
        time.sleep(step)
