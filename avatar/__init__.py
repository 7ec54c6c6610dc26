"""avatar: body model, deformable Gaussian avatar, fitting, rendering and the CLI."""
