"""The knotlab web application: ``server.app.create_app`` builds it (nothing runs at import)."""
