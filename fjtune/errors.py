"""The one error type users see: raised at the edge, printed as one line, exit code 2."""


class FjtuneError(ValueError):
    """Bad input: names the key, the value and what is allowed."""

    def __init__(self, key: str, value, allowed: str):
        self.key, self.value, self.allowed = key, value, allowed
        super().__init__(f"{key}={value!r}: {allowed}")
