"""The application layer over the Python API: the ``idwb`` command line, HTML
reports and the end-to-end demo."""
