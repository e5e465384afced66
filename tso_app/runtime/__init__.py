"""The runtime wing: runs what ``tso_app.cell`` built. The App and its states, the run's data
types and its step report, perception, execution, scenarios, drills, the run record, the
prompts and the signal handling, the console and the touch-off procedure. It imports neither
``tso_app.config`` nor ``tso_app.cell``: everything it needs comes in as built objects."""
