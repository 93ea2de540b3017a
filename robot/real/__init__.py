"""Drivers for the real station: ATI Net F/T (netft.py); the Panda and RealSense drivers follow."""
