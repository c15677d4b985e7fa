"""The live view (``hil view``, docs/how-to/watch-a-run.md): the model of the frames
(:mod:`.model`: signals, counters and the timeline, in bounded memory), the
server on 127.0.0.1 (:mod:`.server`: the page and Server-Sent Events) and the
page itself (``static/``, with uPlot vendored).

May import: ``bus`` and the base modules of ``hil``; it runs no plant."""
