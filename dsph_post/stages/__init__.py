"""Pipeline stages, one module each, and the registry that runs only what a request needs."""
