"""The simulated station: loop runner, scripted operator, headless task sessions."""

from vfkit.station.config import Q_START, TOOL_LENGTH, station_arm
from vfkit.station.loop import LoopRunner, LoopStats
from vfkit.station.operator import ScriptedOperator
from vfkit.station.session import run_task, score

__all__ = [
    "Q_START",
    "TOOL_LENGTH",
    "LoopRunner",
    "LoopStats",
    "ScriptedOperator",
    "run_task",
    "score",
    "station_arm",
]
