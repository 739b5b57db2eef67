"""The model against the data: comparison, the library of physical effects, the
diagnosis and refit, and the modal path (pairing identified modes with the model's,
updating parameters from them)."""
