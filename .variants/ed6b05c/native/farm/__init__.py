"""Rendering an animation on a Dask cluster in chunks of consecutive frames (issue 24): ``plan`` sizes the chunks,
``chunk`` renders one on a worker with one renderer (its trees refit or rebuilt frame to frame, as in a single
process), ``run`` schedules them."""
