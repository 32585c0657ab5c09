"""What is on the table: a Scene puts it in a case before an episode and says whether the task
succeeded. The simulation's scene does both itself; on hardware a person arranges each case and
people judge success (the ballot)."""
from __future__ import annotations

from abc import ABC, abstractmethod


class Scene(ABC):
    simulated: bool  # the scene's clock and objects are simulated (layouts can be drawn, time charged)

    @abstractmethod
    def reset(self, case: int | None, seed: int) -> None:
        """Put the scene in `case` (a simulated scene), or nothing (a person arranges it)."""

    @abstractmethod
    def is_success(self) -> bool | None:
        """The task's success predicate; None where nobody can compute it (hardware)."""

    def prompt(self, case: int | None) -> str | None:
        """What to ask the person arranging the case before an episode; None: nobody needs asking."""
        return None

    def close(self) -> None:
        """Release what the scene holds."""


class SimScene(Scene):
    """The simulated task world (`diffusion_framework.sim.world.SimWorld`): cases, objects, predicate."""

    simulated = True

    def __init__(self, world):
        self.world = world

    def reset(self, case: int | None, seed: int) -> None:
        if case is None:
            raise ValueError("RobotEnv.reset: the simulation needs a case index")
        self.world.reset(case, seed)

    def is_success(self) -> bool | None:
        return self.world.is_success()

    def close(self) -> None:
        self.world.close()


class OperatorScene(Scene):
    """Hardware: a person arranges each case while the arm waits at home, and people judge success."""

    simulated = False

    def reset(self, case: int | None, seed: int) -> None:
        pass

    def is_success(self) -> bool | None:
        return None

    def prompt(self, case: int | None) -> str | None:
        return f"arrange case {case}" if case is not None else "arrange the scene"
