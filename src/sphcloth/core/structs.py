"""Building the ``wp.struct`` instances that kernels take, from the objects whose arrays they group."""


def fill_struct(cls, source=None, prefix: str = "", **fields):
    """A ``cls`` (a ``wp.struct``) whose fields are ``fields`` and otherwise ``source``'s attributes
    ``<prefix>_<field>`` (``<field>`` without a prefix)."""
    out = cls()
    for name in cls.vars:
        attribute = f"{prefix}_{name}" if prefix else name
        setattr(out, name, fields[name] if name in fields else getattr(source, attribute))
    return out
