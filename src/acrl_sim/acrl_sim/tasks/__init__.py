"""Tasks: the contract (:mod:`.api`), the built-in tasks and the registry (:mod:`.registry`)."""
