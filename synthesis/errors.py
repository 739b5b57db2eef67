"""The errors of the synthesis library: what a caller can cause, named and located."""


class SynthesisError(ValueError):
    """An infeasible problem, or a plant that violates an assumption of the method."""


class PlantError(SynthesisError):
    """A plant file or a plant that cannot be used, with the file and key named."""


class SynthesisTimeout(SynthesisError):
    """The time limit was reached before a controller was found."""
