"""TAWE Lab edge code: scenario files, headless simulation runner and the ``tawe`` CLI."""
