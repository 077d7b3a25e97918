"""modarm's own serial protocols, one folder each (codec, host-side link, emulated device).

Each is registered as a ``modarm.links`` entry point like any lab's protocol; core
code never imports these folders by name, it asks :mod:`modarm.plugins`.
"""
