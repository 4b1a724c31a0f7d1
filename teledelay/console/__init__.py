"""``teledelay console``: a person in the loop, from a browser (``docs/console.md``).

- :mod:`.session`: one session, the two live stations with the person's hand;
- :mod:`.server`: the web server (aiohttp), the page's WebSocket, security;
- ``static/``: the page (plain HTML, CSS and JavaScript, no build step).

The server needs the ``console`` extra (``pip install 'teledelay[console]'``).
"""
