"""``acvstereo serve``: a web page for stereo matching (Gradio, the ``web`` extra).

``inference`` is what one request computes (no Gradio needed); ``app`` is the page built on it; the
command that starts the server is ``acvstereo.commands.serve``.
"""
