"""Shared by the avatar tests in sub-folders: this folder is on sys.path (pytest puts a conftest's
folder there), so they import its helpers (`media`) by name."""
