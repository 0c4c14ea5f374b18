"""hwlink — the vehicle link: VideoRay PRO 3 / PRO 4 framing codecs, the serial link, the simulator.

Imports nothing else of rovlog's.
"""
