"""The communication channel between master and slave, one block per direction."""

from .delay import (Channel, delay_samples, constant_schedule, make_channel,
                    channel_send, channel_receive)

__all__ = ["Channel", "delay_samples", "constant_schedule", "make_channel",
           "channel_send", "channel_receive"]
