"""The ground station: asyncio, MAVSDK, Zenoh, sessions on disk, the CLI and the TUI."""
