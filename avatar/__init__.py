"""avatar: body model, Gaussian avatars, fitting and rendering, one sub-package each (body, model,
capture, fit, render), and beside them the application: the CLI, batch jobs and exports."""
