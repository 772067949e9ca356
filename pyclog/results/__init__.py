"""Results that survive anything: the run and campaign store, campaigns and their executors.
Imports the hopper experiment and the engine core, never analysis, validation or tradeoff."""
