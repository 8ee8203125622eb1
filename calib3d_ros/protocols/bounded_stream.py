"""
The byte handling both board parsers share: a bounded receive buffer fed in slices.

A serial peer can send anything; whatever it sends, a parser keeps at most ``max_buffer``
bytes, and one large read is parsed in slices of half that so no valid frame in it is lost.
"""


class BoundedStreamParser:
    """
    Base of a stream parser with ``self._buffer``, ``self.max_buffer`` and ``self.stats``.

    Subclasses implement ``_feed_slice(data)``, which calls ``_append(data)`` and parses.
    """

    def feed(self, data):
        """Add received bytes; return the items (frames or samples) they complete."""
        data = bytes(data or b'')
        step = max(1, self.max_buffer // 2)
        items = []
        for start in range(0, max(1, len(data)), step):
            items += self._feed_slice(data[start:start + step])
        return items

    def _append(self, data):
        """Append ``data``, dropping the oldest bytes beyond the bound; return True if any."""
        if data:
            self._buffer.extend(data)
        if len(self._buffer) <= self.max_buffer:
            return False
        excess = len(self._buffer) - self.max_buffer
        del self._buffer[:excess]
        self.stats.discarded_bytes += excess
        self.stats.overflows += 1
        return True
