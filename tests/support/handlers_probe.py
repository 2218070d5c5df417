"""A module whose ``main`` returns the SIGINT and SIGTERM handlers it runs with, for the
test that ``tlearn_ros.starting.entry`` puts them back as they were before calling it."""

from __future__ import annotations

import signal


def main():
    return signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
