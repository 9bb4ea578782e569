"""Problems of the robot services model: the model, the random generator and JSON files."""

from coalform.problem.generate import GeneratorParams, generate
from coalform.problem.model import Problem, Robot, Task

__all__ = ["GeneratorParams", "Problem", "Robot", "Task", "generate"]
