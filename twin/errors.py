"""Errors the twin raises for bad input. Each message is one line naming the problem;
the CLI prints it without a traceback."""


class TwinError(Exception):
    """Base class: bad input or an impossible request, not a bug."""


class UnknownPhantomError(TwinError):
    pass


class MeshError(TwinError):
    pass


class CenterlineError(TwinError):
    pass


class ActionError(TwinError):
    pass
