"""Errors raised on entry to the core; the add-on catches them once and reports them to the user."""


class SceneError(ValueError):
    """Invalid scene data. ``subject`` names the object (mesh, light, camera) and ``problem`` what is wrong."""

    def __init__(self, subject: str, problem: str):
        super().__init__(f"{subject}: {problem}")
        self.subject = subject
        self.problem = problem


class BudgetError(MemoryError):
    """The scene does not fit the device memory or cache budget the user set."""


class Cancelled(Exception):
    """The user stopped the work (a render's Esc) between two of its steps; nothing half-built is kept."""
