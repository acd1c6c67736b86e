/* One dense layer y = x W + b (ReLU optional) for one input, float32: the inner primitive of the
 * compiled batch-1 networks (learned_values/isaacs/compiled.py). W is row-major (n_in, n_out),
 * except for layers with fewer than 16 outputs, which the packer stores transposed (n_out, n_in).
 *
 * Rows of W whose input is zero are skipped (after a ReLU about half are); the outputs are
 * accumulated in vector registers, 16 vectors (256 floats) at a time, then 8, 4 and 1, then one
 * by one, so every used weight row is read once per block and the accumulators never go through
 * memory. GCC/Clang vector extensions, built with -march=native (AVX-512 where the machine has
 * it); W and b are expected 64-byte aligned (the packer pads every offset). ReLU keeps NaN
 * (y < 0 ? 0 : y), so a non-finite network output is never hidden. idx: scratch of n_in ints.
 *
 * Measured by `dgshield bench shield` (row dense-256x256): 1.2 us for a 256 x 256 layer with
 * about half the inputs zero, against 5.0 us for numpy's h @ W + b and ReLU. */
#include <stdint.h>
#include <string.h>

typedef float v16 __attribute__((vector_size(64)));

static inline v16 load16(const float *p) { v16 v; memcpy(&v, p, sizeof v); return v; }
static inline void store16(float *p, v16 v) { memcpy(p, &v, sizeof v); }

#define BLOCK(NV)                                                                   \
    for (; j + 16 * (NV) <= n_out; j += 16 * (NV)) {                                \
        v16 acc[NV];                                                                \
        for (int v = 0; v < (NV); v++) acc[v] = load16(b + j + 16 * v);             \
        for (int64_t k = 0; k < nz; k++) {                                          \
            const float *row = w + idx[k] * n_out + j;                              \
            const float xi = x[idx[k]];                                             \
            for (int v = 0; v < (NV); v++) acc[v] += xi * load16(row + 16 * v);     \
        }                                                                           \
        for (int v = 0; v < (NV); v++) store16(y + j + 16 * v, acc[v]);             \
    }

static void narrow(const float *wt, const float *b, const float *x, float *y, int64_t n_in,
                   int64_t n_out) {
    /* n_out < 16 (output heads): W stored transposed (n_out, n_in), one dot product per output
     * vectorised over the inputs, instead of n_out dependent scalar chains. */
    for (int64_t j = 0; j < n_out; j++) {
        const float *col = wt + j * n_in;
        v16 acc = {0};
        int64_t i = 0;
        for (; i + 16 <= n_in; i += 16) acc += load16(x + i) * load16(col + i);
        float s = 0.0f;
        for (int v = 0; v < 16; v++) s += acc[v];
        for (; i < n_in; i++) s += x[i] * col[i];
        y[j] = b[j] + s;
    }
}

void dgs_dense(const float *w, const float *b, const float *x, float *y, int64_t n_in,
               int64_t n_out, int64_t relu, int64_t *idx) {
    if (n_out < 16) {
        narrow(w, b, x, y, n_in, n_out);
        if (relu)
            for (int64_t k = 0; k < n_out; k++) y[k] = y[k] < 0.0f ? 0.0f : y[k];
        return;
    }
    int64_t nz = 0;
    for (int64_t i = 0; i < n_in; i++)
        if (x[i] != 0.0f) idx[nz++] = i;
    int64_t j = 0;
    BLOCK(16)
    BLOCK(8)
    BLOCK(4)
    BLOCK(1)
    for (; j < n_out; j++) {
        float s = b[j];
        for (int64_t k = 0; k < nz; k++) s += x[idx[k]] * w[idx[k] * n_out + j];
        y[j] = s;
    }
    if (relu)
        for (int64_t k = 0; k < n_out; k++) y[k] = y[k] < 0.0f ? 0.0f : y[k];
}
