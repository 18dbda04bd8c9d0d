# One answer of live place recognition: the reference place a query place matches best.
# The header's stamp is the query place's time.

std_msgs/Header header
uint32 place                # query place index (in time order)
int32 reference_place       # best reference place, -1 when there was none
int64 reference_t_us        # its time in the reference traverse (µs since the Unix epoch)
float32 distance            # the method's distance to it
float32 margin              # distance of the second best minus that of the best
float32 latency_ms          # from the place time to the answer (NaN when replayed at full speed)
string method               # e.g. ensemble_mean, approximate_T66ms
