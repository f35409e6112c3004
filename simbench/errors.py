"""The one error type a user sees: a bad input, reported as a single line."""


class InputError(Exception):
    """Bad user input (scenario file, CLI value, asset). The CLI prints it as one line and exits 2."""

    def __init__(self, source: str, key: str, expected: str):
        self.source = source
        self.key = key
        self.expected = expected
        where = f"{source}: {key}" if key else source
        super().__init__(f"{where}: {expected}")
