"""One module per physical effect. Each returns a log factor of the link gain, or a
quantity it needs, and is only called when the scene names the effect."""
