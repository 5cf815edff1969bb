"""The world as a scene file describes it: obstacles, their motion models, the simulated sensor."""
