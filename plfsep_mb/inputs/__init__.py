"""The case boundary: TOML case files with units → validated SI `Case` (pydantic, pint), and where the assets are."""
