"""The errors of the identification library: what a caller can cause, named."""


class IdentificationError(ValueError):
    """Data or a request identification cannot use: frequencies, orders, block rows."""
