"""Libraries the tools share; every module directly in tools/ is a command."""
