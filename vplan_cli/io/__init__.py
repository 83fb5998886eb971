"""File models, readers and writers: everything vplan knows about files lives here."""
