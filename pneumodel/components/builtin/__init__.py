"""Built-in components. Every module here that defines ``COMPONENTS`` (a sequence of
:class:`~pneumodel.components.declare.Controller` / ``Driver``) is registered; adding a
component is adding a file."""
