"""`sdfc preview`: a live WebGL2 view of a .sdf file as it is edited (server.py: the aiohttp server;
jobs.py: the compiles and renders, each in a process of its own; patch.py: params written back as
`--set` flags and as a defaults patch; static/: the page and its sphere tracer)."""
