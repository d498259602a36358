"""The dashboard's REST routes, one router per area (FastAPI's APIRouter), included by
:func:`dashboard.app.create_app`."""
