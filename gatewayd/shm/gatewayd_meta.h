/* gatewayd_meta.h - the sidecar of a gatewayd segment, version 1 (the contract is docs/segments.md).
 *
 * Segment <name> is three POSIX objects:
 *   /dev/shm/<name>        the data: exactly sizeof(struct <name>) bytes, as robin_bridge expects
 *   /dev/shm/<name>.meta   this sidecar: struct gatewayd_meta, 128 bytes
 *   /dev/shm/sem.<name>    the semaphore (initial value 1) that guards BOTH objects
 *
 * Host byte order (little-endian on every supported board), natural alignment. Hold the semaphore for every
 * read or write of either object. Each side writes only its own bytes: gatewayd bytes 0..67, the ROS-side
 * writer of a to_device segment bytes 68..87; nobody writes the reserved bytes.
 *
 * A ROS-side writer of a to_device segment, under the semaphore: copy the command into the data object,
 * then writer_seq += 1, writer_wall_ns = CLOCK_REALTIME now, writer_pid = getpid(). gatewayd then records
 * what became of it in applied_seq and result. Valid C11 and C++11.
 */
#ifndef GATEWAYD_META_H
#define GATEWAYD_META_H

#include <stddef.h>
#include <stdint.h>

#define GATEWAYD_META_MAGIC 0x444D5747u /* the bytes "GWMD" */
#define GATEWAYD_META_VERSION 1
#define GATEWAYD_META_SIZE 128
#define GATEWAYD_META_SUFFIX ".meta" /* sidecar shm name = segment name + this */
#define GATEWAYD_META_WRITER_OFFSET 68 /* first byte the ROS-side writer owns */
#define GATEWAYD_META_WRITER_END 88    /* one past its last byte */

/* direction */
#define GATEWAYD_DIR_TO_ROS 1    /* gatewayd writes the data; ROS reads it */
#define GATEWAYD_DIR_TO_DEVICE 2 /* ROS writes the data (a command); gatewayd reads it */

/* quality: how far the data can be trusted */
#define GATEWAYD_QUALITY_NOT_YET 0      /* nothing read from the device yet since gatewayd started */
#define GATEWAYD_QUALITY_GOOD 1         /* fresh */
#define GATEWAYD_QUALITY_STALE 2        /* older than the segment's stale_after */
#define GATEWAYD_QUALITY_COMM_LOST 3    /* the device or its bus does not answer */
#define GATEWAYD_QUALITY_DEVICE_ERROR 4 /* the device answers with errors (e.g. a Modbus exception) */

/* result: what became of the command with writer_seq == applied_seq */
#define GATEWAYD_RESULT_NONE 0         /* no command handled yet */
#define GATEWAYD_RESULT_APPLIED 1      /* written to the device as given */
#define GATEWAYD_RESULT_CLAMPED 2      /* written, with a value clamped into min..max */
#define GATEWAYD_RESULT_REFUSED 3      /* not written: out of range (on_range: refuse), NaN, not encodable */
#define GATEWAYD_RESULT_DEVICE_ERROR 4 /* the device rejected the write or did not answer */

/* flags (to_device) */
#define GATEWAYD_FLAG_HOLDING_SAFE 1 /* the device holds the safe values (deadman fired, startup, after a loss),
                                        not the command the data object holds */

struct gatewayd_meta {
    /* owned by gatewayd */
    uint32_t magic;             /*  0: GATEWAYD_META_MAGIC */
    uint16_t version;           /*  4: GATEWAYD_META_VERSION */
    uint8_t direction;          /*  6: GATEWAYD_DIR_* */
    uint8_t quality;            /*  7: GATEWAYD_QUALITY_* */
    uint64_t layout_hash;       /*  8: must equal <NAME>_LAYOUT_HASH of your generated header */
    uint32_t struct_size;       /* 16: must equal <NAME>_SIZE */
    uint32_t daemon_pid;        /* 20: the gatewayd process */
    uint64_t seq;               /* 24: to_ros: +1 per publish of the data; to_device: +1 per result */
    uint64_t update_mono_ns;    /* 32: CLOCK_MONOTONIC when seq last advanced */
    uint64_t update_wall_ns;    /* 40: CLOCK_REALTIME of that sample (to_ros) or result (to_device) */
    uint64_t heartbeat_mono_ns; /* 48: CLOCK_MONOTONIC of gatewayd's last write to this sidecar */
    uint64_t applied_seq;       /* 56: to_device: the writer_seq that `result` is about */
    uint8_t result;             /* 64: to_device: GATEWAYD_RESULT_* */
    uint8_t flags;              /* 65: to_device: GATEWAYD_FLAG_* */
    uint8_t reserved0[2];       /* 66 */
    /* owned by the ROS-side writer of a to_device segment */
    uint32_t writer_pid;        /* 68 */
    uint64_t writer_seq;        /* 72: +1 per command; the first advance arms gatewayd's deadman */
    uint64_t writer_wall_ns;    /* 80: CLOCK_REALTIME when the command was written */
    uint8_t reserved[40];       /* 88: zero; for later versions */
};

#ifdef __cplusplus
#define GATEWAYD_META_ASSERT(cond, msg) static_assert(cond, msg)
#else
#define GATEWAYD_META_ASSERT(cond, msg) _Static_assert(cond, msg)
#endif
GATEWAYD_META_ASSERT(sizeof(struct gatewayd_meta) == GATEWAYD_META_SIZE, "gatewayd_meta: size");
GATEWAYD_META_ASSERT(offsetof(struct gatewayd_meta, layout_hash) == 8, "gatewayd_meta: layout_hash");
GATEWAYD_META_ASSERT(offsetof(struct gatewayd_meta, seq) == 24, "gatewayd_meta: seq");
GATEWAYD_META_ASSERT(offsetof(struct gatewayd_meta, result) == 64, "gatewayd_meta: result");
GATEWAYD_META_ASSERT(offsetof(struct gatewayd_meta, flags) == 65, "gatewayd_meta: flags");
GATEWAYD_META_ASSERT(offsetof(struct gatewayd_meta, writer_pid) == GATEWAYD_META_WRITER_OFFSET,
                     "gatewayd_meta: writer_pid");
GATEWAYD_META_ASSERT(offsetof(struct gatewayd_meta, writer_seq) == 72, "gatewayd_meta: writer_seq");
GATEWAYD_META_ASSERT(offsetof(struct gatewayd_meta, reserved) == GATEWAYD_META_WRITER_END,
                     "gatewayd_meta: reserved");

#endif /* GATEWAYD_META_H */
