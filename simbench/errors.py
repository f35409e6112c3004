"""The one error type a user sees: a bad input, reported as a single line."""


class InputError(Exception):
    """Bad user input (scenario file, CLI value, asset). The CLI prints it as one line and exits 2."""

    def __init__(self, source: str, key: str, expected: str):
        self.source = source
        self.key = key
        self.expected = expected
        where = f"{source}: {key}" if key else source
        super().__init__(f"{where}: {expected}")


class SimulationError(Exception):
    """The simulation blew up (NaN or runaway state): reported as one line naming frame and object."""

    def __init__(self, frame: int, obj: str, what: str):
        self.frame = frame
        self.obj = obj
        super().__init__(f"frame {frame}: {obj}: {what}")
