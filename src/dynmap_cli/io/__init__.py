"""Map files, images, reports and output folders."""
