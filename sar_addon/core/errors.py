"""The error a fill raises for its user: every layer raises it, the operator reports it."""


class FillError(ValueError):
    """A fill that cannot go ahead; the message says why and what to do."""
