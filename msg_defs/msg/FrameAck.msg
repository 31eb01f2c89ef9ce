# Offline lockstep: a consumer node says it has processed frame `frame` and published
# all of its own outputs for it. Published on /pipeline/ack (reliable).

std_msgs/Header header          # stamp: simulation time of the acknowledged frame
string node                     # fully qualified name of the acknowledging node
uint64 frame                    # acknowledged frame index
