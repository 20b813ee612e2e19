"""The onboard application: settings, the fixed-rate loop, safety, missions, API, CLI."""
