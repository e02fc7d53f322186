"""Register profiles shipped with the package, one TOML file per regulator model.

Load them with :func:`drivers.regulator.profile.load_profile` by name (the file name without ``.toml``).
"""

__all__: list[str] = []
