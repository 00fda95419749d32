"""Path tracing: sampling, lights, and the feature-specialised path tracing kernel."""
