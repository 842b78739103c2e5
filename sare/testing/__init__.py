"""sare's conformance tests, installed with the package so a plugin's own CI can run them against
its components: ``python -m pytest --pyargs sare.testing -k NAME`` (needs pytest: the ``test``
extra). :mod:`sare.testing.fixtures` holds the small fractured objects they run on."""
