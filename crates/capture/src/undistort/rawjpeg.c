/*
 * Thin shim over the libjpeg(-turbo) API for raw (planar, downsampled)
 * decoding one iMCU row at a time; see rawjpeg.rs.
 *
 * libjpeg reports fatal errors through error_exit, which must not return.
 * Here error_exit formats the message and longjmps back into the shim
 * function that made the libjpeg call (each one sets its own jmp_buf), so
 * the jump never crosses a Rust frame. Warnings (corrupt data that libjpeg
 * recovers from) are kept as the first warning's message and counted by
 * libjpeg in err.num_warnings; nothing is printed.
 */
#include <setjmp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <jpeglib.h>

typedef struct gr_jpeg {
    struct jpeg_decompress_struct cinfo;
    struct jpeg_error_mgr jerr;
    jmp_buf jump;
    char message[JMSG_LENGTH_MAX];
    char warning[JMSG_LENGTH_MAX];
} gr_jpeg;

static void gr_error_exit(j_common_ptr cinfo) {
    gr_jpeg *g = (gr_jpeg *)cinfo->client_data;
    (*cinfo->err->format_message)(cinfo, g->message);
    longjmp(g->jump, 1);
}

static void gr_output_message(j_common_ptr cinfo) {
    gr_jpeg *g = (gr_jpeg *)cinfo->client_data;
    if (g->warning[0] == 0) {
        (*cinfo->err->format_message)(cinfo, g->warning);
    }
}

gr_jpeg *gr_jpeg_new(void) {
    gr_jpeg *volatile g = (gr_jpeg *)calloc(1, sizeof(gr_jpeg));
    if (g == NULL) {
        return NULL;
    }
    g->cinfo.err = jpeg_std_error(&g->jerr);
    g->jerr.error_exit = gr_error_exit;
    g->jerr.output_message = gr_output_message;
    g->cinfo.client_data = g;
    if (setjmp(g->jump)) {
        free(g);
        return NULL;
    }
    jpeg_create_decompress(&g->cinfo);
    return g;
}

void gr_jpeg_free(gr_jpeg *g) {
    if (g != NULL) {
        jpeg_destroy_decompress(&g->cinfo);
        free(g);
    }
}

const char *gr_jpeg_message(const gr_jpeg *g) { return g->message; }

const char *gr_jpeg_warning(const gr_jpeg *g) { return g->warning; }

long gr_jpeg_warnings(const gr_jpeg *g) { return g->jerr.num_warnings; }

/*
 * Reads the header of `data` and starts raw decompression (planar output,
 * accurate integer IDCT, as TurboJPEG's default). On success fills the image
 * size, the colour space (1 grey, 3 YCbCr, other values as J_COLOR_SPACE),
 * the component count and each component's (h, v) sampling factors and
 * rows per iMCU row. Returns 0, or -1 with the message set.
 */
int gr_jpeg_begin(gr_jpeg *g, const unsigned char *data, unsigned long len, int *width, int *height,
                  int *color_space, int *components, int factors[6], int imcu_rows[3], int *imcu_count) {
    g->message[0] = 0;
    g->warning[0] = 0;
    if (setjmp(g->jump)) {
        jpeg_abort_decompress(&g->cinfo);
        return -1;
    }
    g->jerr.num_warnings = 0;
    jpeg_mem_src(&g->cinfo, data, len);
    jpeg_read_header(&g->cinfo, TRUE);
    *width = (int)g->cinfo.image_width;
    *height = (int)g->cinfo.image_height;
    *color_space = (int)g->cinfo.jpeg_color_space;
    *components = g->cinfo.num_components;
    if (g->cinfo.num_components < 1 || g->cinfo.num_components > 3) {
        snprintf(g->message, sizeof g->message, "JPEG has %d components", g->cinfo.num_components);
        jpeg_abort_decompress(&g->cinfo);
        return -1;
    }
    g->cinfo.raw_data_out = TRUE;
    g->cinfo.do_fancy_upsampling = FALSE;
    g->cinfo.dct_method = JDCT_ISLOW;
    g->cinfo.scale_num = 1;
    g->cinfo.scale_denom = 1;
    jpeg_start_decompress(&g->cinfo);
    for (int i = 0; i < g->cinfo.num_components; i++) {
        jpeg_component_info *c = &g->cinfo.comp_info[i];
        factors[2 * i] = c->h_samp_factor;
        factors[2 * i + 1] = c->v_samp_factor;
        imcu_rows[i] = c->v_samp_factor * c->DCT_scaled_size;
    }
    *imcu_count = (int)g->cinfo.total_iMCU_rows;
    return 0;
}

/* Decodes the next iMCU row into `rows[c][r]`. Returns 0, or -1 with the message set. */
int gr_jpeg_read_imcu(gr_jpeg *g, unsigned char **rows[3]) {
    if (setjmp(g->jump)) {
        jpeg_abort_decompress(&g->cinfo);
        return -1;
    }
    JDIMENSION want = (JDIMENSION)(g->cinfo.max_v_samp_factor * g->cinfo.min_DCT_scaled_size);
    JDIMENSION got = jpeg_read_raw_data(&g->cinfo, (JSAMPIMAGE)rows, want);
    if (got != want) {
        snprintf(g->message, sizeof g->message, "decoder returned %u of %u rows", (unsigned)got, (unsigned)want);
        jpeg_abort_decompress(&g->cinfo);
        return -1;
    }
    return 0;
}

/* Finishes the image (reads to EOI). Returns 0, or -1 with the message set. */
int gr_jpeg_finish(gr_jpeg *g) {
    if (setjmp(g->jump)) {
        jpeg_abort_decompress(&g->cinfo);
        return -1;
    }
    /* Rows not read (an early stop) are skipped by aborting instead. */
    if (g->cinfo.output_scanline < g->cinfo.output_height) {
        jpeg_abort_decompress(&g->cinfo);
        return 0;
    }
    jpeg_finish_decompress(&g->cinfo);
    return 0;
}

void gr_jpeg_abort(gr_jpeg *g) { jpeg_abort_decompress(&g->cinfo); }
