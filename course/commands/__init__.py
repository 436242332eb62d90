"""The ``course`` commands' glue, one module each (``course/cli.py`` only dispatches).

Each module holds its command's options (one dataclass: ``course.options``,
or an import of the engine's), the checks of its input that need the file system, and
``run(options) -> int``, in ``COMMAND`` (a :class:`~course.options.Command`).
Importing one is cheap: the work (torch, OpenCV, the instructor's tools) is imported when
the command runs. The instructor's commands are in ``course.instructor.commands``.
"""
