/* reorder.cl: moving the grains to another memory order (pyclog/core/memory_order.py) on the device.
 *
 * The new slot k takes what old slot from[k] held: each per-grain buffer is copied row by row, as 32-bit
 * words (a bitwise copy, whatever the row holds), into a scratch buffer that the host then copies back.
 * The neighbour lists hold slots, so their entries are renamed too (old slot s -> to[s]); each list keeps
 * its order, which is by neighbour id and so the same in any memory order.
 */

__kernel void permute_rows(const int n, const int row_words, __global const int *from,
                           __global const uint *src, __global uint *dst) {
    const size_t w = get_global_id(0);
    if (w >= (size_t)n * (size_t)row_words) return;
    const size_t k = w / (size_t)row_words, c = w - k * (size_t)row_words;
    dst[w] = src[(size_t)from[k] * (size_t)row_words + c];
}

__kernel void permute_lists(const int n, const int cap, __global const int *from, __global const int *to,
                            __global const int *old_count, __global const int *src, __global int *dst) {
    const size_t w = get_global_id(0);
    if (w >= (size_t)n * (size_t)cap) return;
    const size_t k = w / (size_t)cap, c = w - k * (size_t)cap;
    const int i = from[k];
    dst[w] = (int)c < old_count[i] ? to[src[(size_t)i * (size_t)cap + c]] : 0;
}
