"""Request and response bodies, one module per resource: ``*Create`` (input), ``*Public``
(one resource), ``Page[...]`` (lists)."""
