# Offline lockstep: a consumer node says it has processed frame `frame` and published
# all of its own outputs for it. Published on /pipeline/ack (reliable).

std_msgs/Header header          # stamp: simulation time of the acknowledged frame
uint8 KIND_READY = 0            # the node is subscribed to its inputs and ready for frame 0
uint8 KIND_FRAME = 1            # the node has processed `frame` and published its outputs for it
uint8 kind
string node                     # fully qualified name of the acknowledging node
uint64 frame                    # acknowledged frame index
