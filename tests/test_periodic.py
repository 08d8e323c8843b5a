"""app.periodic: the thread behind the expiry sweeper and the input warm-up."""

import threading

from app.periodic import Periodic


def test_a_failed_round_does_not_end_the_thread():
    rounds = []
    third = threading.Event()

    def task() -> None:
        rounds.append(len(rounds))
        if len(rounds) == 1:
            raise RuntimeError("the first round fails")
        if len(rounds) == 3:
            third.set()

    loop = Periodic("test-periodic", 0.01, task, at_once=True)
    loop.start()
    assert third.wait(10), rounds
    loop.stop()
    assert loop.stopping and not loop._thread.is_alive()


def test_without_at_once_the_first_round_waits_an_interval():
    ran = threading.Event()
    loop = Periodic("test-periodic", 30.0, ran.set, at_once=False)
    loop.start()
    assert not ran.wait(0.2)
    loop.stop()
    assert not ran.is_set()
