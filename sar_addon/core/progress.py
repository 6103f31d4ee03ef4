"""A fill's progress on a terminal, one line rewritten in place; none where the stream is a pipe or
a file, whose reader wants the result line alone."""


class TerminalProgress:
    """A callable taking the share done (0..1) that redraws `label NN%` on `stream` when the
    share reaches a new whole percent; does nothing unless `stream` is a terminal."""

    def __init__(self, stream, label):
        self.stream, self.label, self.shown = stream, label, None
        self.live = bool(getattr(stream, "isatty", lambda: False)())

    def __call__(self, share):
        pct = int(100 * min(max(share, 0.0), 1.0))
        if not self.live or pct == self.shown:
            return
        self.shown = pct
        self.stream.write(f"\r{self.label} {pct:3d}%")
        self.stream.flush()

    def done(self):
        """Clear the line, so the result line that follows stands alone."""
        if self.live and self.shown is not None:
            self.stream.write("\r\033[K")
            self.stream.flush()
        self.shown = None
