"""Control design on physical models: local loops (velocity damping, blends) on a
system, and synthesis specifications that turn a model into a generalized plant for
:mod:`synthesis`, with the robust-design policy."""
